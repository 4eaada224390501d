# pretrain=cpu_tiny: a ViT-Ti/16 at 128 px that pretrains in minutes on a 2-core CPU. A
# working-pipeline check, not the paper's model: a 2-block, 128-wide decoder (the paper's is 8
# blocks) and a higher base learning rate for a run of 500 steps; meant for evalkit's own
# renders (data=suite:metaworld).
size: t16
input_size: 128
decoder_dim: 128
decoder_depth: 2
decoder_heads: 4
batch_size: 32
repeats: 2
epochs: 25
epoch_length: 640       # items per epoch: 20 steps of 32
warmup_epochs: 2
blr: 1.0e-3
save_every: 10
log_every: 20
suite_episodes: 8
