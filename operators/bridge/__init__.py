"""The bpy bridge under the operators: everything that reads or writes Blender data.

- ``job``: one bake of one object (check, bake, file, images), shared by the operator and
  ``bake.py``
- ``mesh_data``: the evaluated mesh as a ``core.soup.TriangleSoup``; what makes an object bakeable
- ``node_eval``: displacement from a Geometry Nodes group
- ``images``, ``material``: the baked maps into Blender images and the object's material
- ``settings``: the Scene settings of the panel; ``status``: what the panel shows of the last bake
- ``compat``: the differences between the supported Blender versions; ``demo``: the paper's example
"""
