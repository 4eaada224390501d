# Franka Kitchen (R3M's five tasks rebuilt on the Gymnasium-Robotics kitchen model). Suite
# facts live in evalkit/envs/franka_kitchen.py; this file holds the suite's values for each
# protocol (they override conf/protocol/*.yaml).
name: franka_kitchen
policy: r3m            # R3M FCNetwork: BatchNorm1d + MLP (256, 256) tanh, last Linear x1e-2
protocols:
  paper:               # R3M evaluation/r3meval: 20,000 steps, batch 32, Adam 1e-3, 50 rollouts per 1,000 steps
    demos: 25
    seeds: [0, 1000, 2000, 3000]  # the ToBo paper's 4 seeds, spaced so that no two share an evaluation episode
    train:
      unit: step
      length: 20000          # whole epochs until the step count passes 20,000 (20,007 with 25 demos)
      batch_size: 32
      optimizer: adam
      lr: 1.0e-3
      sampling: replacement  # BC.fit: int(N / 32) minibatches per epoch, np.random.choice(N, size=32)
      eval_every: 1000       # after the epoch that reaches or crosses each multiple of 1,000 steps
      eval_offset: 0
    eval:
      episodes: 50
      seed_mode: epoch       # base seed = seed + the 0-based epoch just trained; episode j: base + j
  quick:
    demos: 5
    seeds: [0, 1000, 2000]
    train:
      unit: step
      length: 300
      batch_size: 32
      sampling: replacement
      eval_every: 150
      eval_offset: 0
    eval:
      episodes: 5
      seed_mode: epoch
