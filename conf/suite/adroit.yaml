# Adroit (CortexBench's pen-v0 and relocate-v0, rebuilt on Gymnasium-Robotics' Adroit models).
# Suite facts live in evalkit/envs/adroit.py: camera vil_camera, proprioception qpos[:24] (pen)
# / qpos[:30] (relocate), horizons 100 / 200, success = goal_achieved on > 20 / > 25 steps.
# This file holds the suite's values for each protocol (they override conf/protocol/*.yaml).
name: adroit
policy: cortexbench     # BatchNorm1d + MLP (256, 256, 256) ReLU, 3-frame flare history
protocols:
  paper:                # eai-vc Adroit_BC_config.yaml: 100 demos, 100 epochs, eval every 5 with 25 episodes
    demos: 100
    # seeds: conf/protocol/paper.yaml's five (RSP's Adroit script runs seeds 1-5, whose evaluation
    # episodes seed + j overlap: 24 of 25 shared between consecutive seeds; see docs/protocols.md)
    eval:
      episodes: 25
  quick:                # CPU minutes: 5 demos, 5 episodes, 20 epochs (evaluations at 11 and 20)
    demos: 5
    eval:
      episodes: 5
