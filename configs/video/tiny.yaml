# Random-weight Wan2.2 pipeline built in code (no download): exercises the video-model path on a CPU in seconds.
# Its frames are noise-like; use it for plumbing and tests, not results.
# python infer.py model=dog video=tiny prompt="a dog walking" render.width=64 render.height=64
backend: tiny
model_id: ""
tiny_kind: ti2v          # ti2v (TI2V-5B layout) | a14b (two experts, boundary 0.9)
num_frames: 9            # 4k+1
fps: 16.0
width: 64                # multiples of 32 (ti2v) or 16 (a14b)
height: 64
steps: 2
guidance_scale: 5.0
guidance_scale_2: null
flow_shift: 5.0
negative_prompt: ""
prompt_template: "{prompt}. Multi-layer render: semi-transparent mesh, opaque skeleton with grey bones and colored joint disks, static camera, plain background."
lora: []
lora_scale: 1.0
lora_target: auto        # auto (lora_info.json, else both) | both | high | low
device: cpu
dtype: float32
cpu_offload: false
seed: 0
crf: 18
