# The CPU-minutes variant: same pipeline, fewer demos, episodes and epochs, 224x224 renders
# fed to the backbone without resize/crop, embeddings in bf16 where this machine runs bf16
# faster than fp32 (precision: auto), otherwise fp32. Every reduction is named in the
# record's `protocol` section and in the benchmark id.
name: quick
description: CPU-minutes variant with fewer demos, episodes and epochs
demos: 5
render_size: 224          # render 224x224 directly: no Resize(256) + CenterCrop(224)
crop_pct: 1.0             # no resize: the 224 render is the network input
precision: auto           # bf16 where a start-up probe finds it faster here (AMX, AVX512-BF16, CUDA), else fp32
interpolation: null
demo_noise: 0.0           # execution noise of the expert while demos are recorded (DART); 0: noise-free
demo_noise_corr: 0.0      # lag-1 autocorrelation of that noise (AR(1) per action entry); 0: independent
demo_max_steps: null      # train on at most this many steps of each demo; null: whole demos
seeds: [0, 1000, 2000]    # `seeds=protocol` sweeps these; spaced so that no two share an evaluation episode
train:
  unit: epoch
  length: 20
  batch_size: 256
  optimizer: adam
  lr: 1.0e-3
  weight_decay: 0.0
  sampling: shuffle
  eval_every: 10          # after 11 and 20 epochs (the paper's offset rule)
  eval_offset: 1
  eval_at_start: false
  eval_at_end: true
eval:
  episodes: 5
  seed_mode: same
  stop_on_done: true
  max_steps: null   # the task's horizon
