"""Storage and apply: the operator as CSR buffers, its autograd apply, and files.

- :mod:`.sparse_apply`: the CSR product and its transposed backward (``CSRPair``), compile path;
- :mod:`.operator`: :class:`SparseOperator`, the Module base of every operator (casts, devices,
  ``spectrum_bounded``);
- :mod:`.persistence`: versioned, atomically written files and the cache's content hash.
"""
