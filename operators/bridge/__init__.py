"""The bpy bridge under the operators: everything that reads or writes Blender data.

- ``job``: one bake of one object (check, bake, file, images), shared by the operator and
  ``bake.py``
- ``batch``: job files run on local worker processes or a Dask cluster
- ``mesh_data``: the evaluated mesh as a ``core.soup.TriangleSoup``; what makes an object bakeable
- ``node_eval``: displacement from a Geometry Nodes group, evaluated by Blender
- ``material_inspect``: what a material's displacement reads, from its node tree: the panel's
  summary line and the refusals
- ``material_eval``: displacement from the object's materials, evaluated by Cycles
- ``blender_output``: what Blender prints during the evaluation's Cycles bakes, captured and
  sorted (its warnings and errors become the bake's)
- ``material``: Apply to Material, the baked map wired into the object's materials
- ``images``: the Blender images of the baked maps, made or reused in place
- ``props``: the Scene properties of the panel (``bpy.types.Scene.displaced_normals``)
- ``status``: what the panel shows of the last bake (its warnings)
- ``compat``: the differences between the supported Blender versions
- ``demo``: the paper's example sphere
"""
