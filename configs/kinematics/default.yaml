# 2D kinematics (paper §3.3). skeleton: the drawn skeleton's 2D forward kinematics fitted to every disk
# at once (robust loss, temporal prior on local angles; animaspark/motion/solve2d.py) | direct: atan2 bone
# angles read off each joint's own tracks, Procrustes over several children (procrustes: same) |
# longest: one child (ablation). Wide round trip (animaspark/evaluation/benchmark.py cases: 81 scored clips of
# assets/ and wide/, colour tracker), mean recovery direct -> skeleton: 0.61 -> 0.75 clean,
# 0.60 -> 0.74 at h264:30+blur:1, 0.23 -> 0.57 at h264:36+blur:2+color:10 (mean planar oracle 0.66).
solver: skeleton
sigma: 0.5             # direct/longest: smoothing along time, frames (0: none)
min_bone_px: 3.0       # direct: bones shorter than this in the base image carry no angle; skeleton: least lever arm
fill: interpolate      # direct: lost tracks: interpolate | hold
translate_root: true
estimated_weight: 0.25    # direct: positions the tracker estimated under an occluding disk
# skeleton: weights per pixel of lever arm (solve2d.py docstring); tuned on wide/ (26 clips, 3 rungs)
robust: huber          # huber | cauchy | l2
robust_px: 2.0         # residual where the robust loss starts to discount a disk (px)
smooth: 0.1            # angular acceleration (0.5 cost 0.05 recovery on attacks and kicks)
velocity: 0.05         # angular velocity: holds a joint through gaps
local: 0.002           # local angle towards the base pose: a joint seen nowhere keeps its pose
rigid: 0.3             # sibling bones of one joint turning apart
hidden_weight: 0.0     # positions the tracker estimated but did not see (0: the chain carries them)
cover: 0.5             # a covered joint the solve puts in the open is pulled under the nearest disk seen that frame
hold: 0.01             # an angle no disk reaches for over hold_after frames is damped toward the base pose
hold_after: 8          # frames (the damping ramps in over as many again)
iterations: 5          # Gauss-Newton steps at most
max_overlong: 0.1      # over this share of seen bones longer than a rigid bone can show: the joints whose disks the fit misses are left out (0: off)
