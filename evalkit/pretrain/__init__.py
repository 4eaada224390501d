"""``python -m evalkit pretrain``: ToBo, MAE and SiamMAE pretraining on one ViT implementation.

- :mod:`evalkit.pretrain.models`: the encoder (the zoo's timm ViT names), the shared decoder and
  the three objectives.
- :mod:`evalkit.pretrain.train`: the loop (AdamW, MAE-family schedule), checkpoints in the official
  layout, bit-exact resume, DistributedDataParallel.
- :mod:`evalkit.pretrain.cli`: the command line, the presets (``conf/pretrain/*.yaml``) and the
  ``data=suite:<suite>`` source rendered from evalkit's own experts.
- :mod:`evalkit.pretrain.data`: frame pairs with the crop and flip shared by both frames and
  repeated sampling; the sources it reads:
- :mod:`evalkit.pretrain.source_base`: what every clip source provides (lengths, frame rates,
  skipped and failed clips counted across DataLoader workers), ``ClipReadError``, ``natural_key``.
- :mod:`evalkit.pretrain.sources`: in-memory clips, folders of frame sequences, and
  ``parse_source`` choosing the source a ``data=`` path names.
- :mod:`evalkit.pretrain.video`: a folder of videos decoded with PyAV, with an index cache.
"""
