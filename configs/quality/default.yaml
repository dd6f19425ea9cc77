# Automatic checks on each generated video (animaspark/quality/: checks.py measures, verdict.py judges): candidates
# are ranked by them and a run whose candidates all fail stops with the scores (quality_gate=false lets it go on).
#
# Operating point (scripts/door_bench.py --per-rig 1: 23 clips of ../shared/assets + wide, one per rig, 49 frames;
# 276 faithful copies, 358 failure copies of which 193 cost > 0.3 recovery): faithful copies passed 1.00 (every rung
# 1.00 but the harsh one, crf 36 + blur 2 + colour drift, 0.96: its one refusal is a copy the tracker loses, recovery
# 0.005 against 0.61 clean); damaging failures caught 0.82: joints erased or smeared 1.00, hallucinated disks 1.00,
# skeleton ahead of its mesh 0.98 (shift 2 / 4 / 8 frames: 0.94 / 1.00 / 1.00), still 1.00, another model 1.00, late
# start 1.00, mirror 0.96 (a symmetric rig), another clip of the same rig 0.06-0.11 (no check reads the prompt).
# Chosen again leaving each rig out (its thresholds from the other 22, door_bench's "Held out"): the same passes and
# catches. Through video=file (an mp4, read back and registered): the same passes on every rung, recovery within 0.01.
# Spearman(score, recovery) over each clip's copies, mean / median: total 0.59 / 0.62, in the gate's order (passing
# candidates first) 0.60 / 0.62; 0.68 / 0.72 and 0.71 / 0.73 without the other clips. As curation's filter on
# a batch with 60% failures: 0% of good clips lost (1 in 1000), 29% of kept clips failures (21% counting the damaging
# ones only, 2% without the other clips of the rig).
min_frame0_found: 0.7      # found in frame 0 or tracked in frames 1-2; faithful min 0.62 (the lost harsh copy), p2 1.00
min_visible: 0.6
min_bone_stability: 0.7
min_in_silhouette: 0.9     # faithful min 0.98 (mesh in an annulus of 1.6-4.5 radii, joints with mesh around them in frame 0)
max_extra_disks: 2         # faithful max 6 (the lost harsh copy), else <= 2; 4 ghosts for 60% of the clip: 3-4
min_motion_px: 1.0
max_lost_fraction: 0.45    # a disk gone (lost, and no disk colour where it is solved): faithful max 0.39 (harsh rung through an mp4); erased / smeared 0.49-0.9
max_foreshortening: 0.8    # clean wide clips (dinosaur attacks, a dance) read 0.5-0.62: 0.35 refused 18% of faithful copies
max_sync_lead: 0.1         # at 49 frames (x sqrt(48/steps) on shorter clips): faithful max 0.065 (276 copies; 24-frame
                           # synthetic clips 0.136 against 0.144); the lowest shifted skeletons 0.078 (a fish, shift 2), 0.11-0.17
min_frame0_psnr: 25.5      # faithful min 26.3 dB (harsh rung; quarter size, colour-fitted); late starts, mirrors <= 25.2
