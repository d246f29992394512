"""Mesh input: validated arrays, file loading and the per-vertex geometry every stage shares.

- :mod:`.checks`: ``mesh_arrays`` (a mesh object or arrays), ``check_mesh``, ``check_rows``,
  ``check_manifold_edges``, ``check_orientation``; each error names the argument and its shape;
- :mod:`.geometry`: face areas, the lumped mass A(p)/3, edge lengths, normals, components,
  boundary vertices (plain NumPy, no checks);
- :mod:`.readers` and :mod:`.loading`: ``load_mesh`` (OBJ, OFF, PLY, STL and what trimesh reads);
- :mod:`.report`: ``describe_mesh``, the facts ``torch-lbo check`` prints.
"""
