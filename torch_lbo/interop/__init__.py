"""Adapters to the mesh-learning stacks people already use; each submodule is imported by name.

- :mod:`torch_lbo.interop.diffusionnet`: DiffusionNet's operator tuple (``get_operators``) from
  torch_lbo's operators (no extra: DiffusionNet itself is not needed).
- :mod:`torch_lbo.interop.pyg`: PyTorch Geometric (``pip install 'torch-lbo[pyg]'``): a transform
  that puts the operator, mass, eigenbasis and gradient on a ``Data(pos, face)``, and the batched applies.

Importing this package imports nothing (no torch_geometric).
"""
