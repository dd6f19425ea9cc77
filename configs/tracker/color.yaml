# Follow each joint by its unique colour with a constant-velocity prior (CPU default).
name: color
search_radius: 3.0   # search window around the prediction, in disk radii
min_area: 0.3        # share of the frame-0 disk area needed to call a joint seen
partial_area: 0.95   # below this share the centre comes from a circle fit on the free rim (disk partly covered)
min_rim: 0.35        # ... which must see this share of the rim, else the joint counts as hidden
max_jump: 4.0        # moves beyond the prediction larger than this many radii are refused (lost)
max_color_distance: 0.35  # pixels farther than this (RGB in [0,1]) from every joint colour belong to none
recolor_every: 4     # frames between checks of the video's colour drift (0: never)
recolor_min: 0.02    # re-classify pixels when the joint colours drifted by more than this (RGB in [0,1])
skeleton_prior: true # look for a joint its own motion did not find where its chain puts it (bone angular velocity)
