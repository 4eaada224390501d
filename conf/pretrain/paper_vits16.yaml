# pretrain=paper_vits16: the ToBo paper's recipe. ViT-S/16 at 224, a decoder of 8 blocks
# (512 wide, 16 heads, as the released code), batch 1536, 400 epochs with 40 of warm-up, AdamW
# (0.9, 0.95), weight decay 0.05, base lr 1.5e-4 x batch / 256, repeated sampling 2, target
# masking 0.9, frame gap in [4, 96] at 30 fps, crop scale (0.5, 1) shared by both frames.
# data= a Kinetics-400 folder (<class>/<id>.mp4); one GPU with bf16 autocast, or torchrun.
# The paper's ablations (ViT-B/16, 100 epochs there) are keys over this preset: mask_ratio,
# num_bottleneck (1|2|4|8), gap_max (48|96|144), temporal_difference (false: the target is its own
# reference), reference_frames (4) with reference_encoding (joint|separate), aux_weight (0: off).
size: s16
input_size: 224
decoder_dim: 512
decoder_depth: 8
decoder_heads: 16
batch_size: 1536
repeats: 2
epochs: 400
warmup_epochs: 40
blr: 1.5e-4
loader_workers: 10
save_every: 20
log_every: 50
