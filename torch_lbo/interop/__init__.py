"""Adapters to other stacks: each submodule needs its own optional extra and is imported by name.

- :mod:`torch_lbo.interop.pyg`: PyTorch Geometric (``pip install 'torch-lbo[pyg]'``): a transform
  that puts the operator, mass and eigenbasis on a ``Data(pos, face)``, and the batched applies.

Importing this package imports nothing (no torch_geometric).
"""
