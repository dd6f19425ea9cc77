# Multi-layer image: I1 mesh (shaded, semi-transparent) under I2 skeleton (grey bones, colour disks).
width: 832
height: 480
mesh_alpha: 0.5
background: [1.0, 1.0, 1.0]
mesh_color: material    # material (base colour + texture) | grey
joint_radius: 0.012     # disk radius, fraction of the frame height
bone_width: 0.005       # bone line width, fraction of the frame height
bone_color: [0.5, 0.5, 0.5]
joints: deform          # deform: joints that move the mesh (drops IK/pole targets) | all
max_joints: 500         # rigs with more joints are refused at load, before their data is read
colors:                 # paper's max-min distance scheme
  seed: 0
  n_candidates: 20000
  min_chroma: 0.4       # drop candidates near the grey axis (max - min channel)
  min_value: 0.35       # drop near-black
  min_distance: 0.1     # fail when the joints' colours cannot stay this far apart
  avoid_distance: 0.3   # drop candidates this close to a colour of the mesh layer
