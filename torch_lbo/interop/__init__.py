"""Adapters to the mesh-learning stacks people already use: :mod:`torch_lbo.interop.diffusionnet`
(DiffusionNet's operator tuple). Nothing here is imported by ``import torch_lbo``."""
