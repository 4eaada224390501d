"""Frozen visual backbones: the contract, the registry, and the built-in zoo.

What a plug-in package needs is importable from here: the contract (:class:`Backbone`,
:class:`Preprocessing` and the ImageNet normalisation constants, :class:`WeightsInfo`), the decorator (:func:`register_backbone`),
and the zoo's declarative machinery (:class:`ZooSpec`, :func:`make_zoo_backbone`, the
filter helpers :func:`take_entry` and :func:`clean`, :class:`PublishedWeights`). See
``docs/adding-a-backbone.md``.
"""

from evalkit.backbones.base import IMAGENET_MEAN, IMAGENET_STD, Backbone, Preprocessing, WeightsInfo
from evalkit.backbones.registry import backbone_entry, create_backbone, list_backbones, register_backbone
from evalkit.backbones.sources import PublishedWeights
from evalkit.backbones.zoo import ZooSpec, clean, make_zoo_backbone, take_entry

__all__ = ["IMAGENET_MEAN", "IMAGENET_STD", "Backbone", "Preprocessing", "PublishedWeights", "WeightsInfo", "ZooSpec", "backbone_entry", "clean",
           "create_backbone", "list_backbones", "make_zoo_backbone", "register_backbone", "take_entry"]
