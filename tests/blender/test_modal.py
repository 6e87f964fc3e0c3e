"""The modal bake (the interface's path) driven by hand: the bpy module has no event loop, so
the test plays it, sending timer and Esc events to the operator's own invoke() and modal()."""

import os
import time
import types

import numpy as np
import pytest

from helpers import add_grid, add_sphere, image_rgb, move_uvs_raw


class _WindowManager:
    def __init__(self, real):
        self.real = real
        self.progress = []
        self.timers = 0
        self.handlers = 0

    def progress_begin(self, lo, hi):
        self.progress.append(("begin", lo, hi))

    def progress_update(self, value):
        self.progress.append(("update", value))

    def progress_end(self):
        self.progress.append(("end",))

    def event_timer_add(self, step, window=None):
        self.timers += 1
        return object()

    def event_timer_remove(self, timer):
        self.timers -= 1

    def modal_handler_add(self, op):
        self.handlers += 1


class _Workspace:
    def __init__(self):
        self.status = []

    def status_text_set(self, text):
        self.status.append(text)


class _Context:
    """What the operator reads from its context, with a window so that it goes modal."""

    def __init__(self, bpy):
        self.bpy = bpy
        self.scene = bpy.context.scene
        self.active_object = bpy.context.active_object
        self.selected_objects = list(bpy.context.selected_objects)
        self.window_manager = _WindowManager(bpy.context.window_manager)
        self.workspace = _Workspace()
        self.window = object()

    def evaluated_depsgraph_get(self):
        return self.bpy.context.evaluated_depsgraph_get()


def _operator(bpy, cls=None, names=("invoke", "modal", "execute", "_start", "_finish", "_end", "_refuse", "_stop")):
    """An object carrying the operator's methods (Blender makes operator instances itself)."""
    cls = cls or bpy.types.OBJECT_OT_bake_displaced_normals
    op = types.SimpleNamespace(reports=[])
    op.report = lambda kind, text: op.reports.append((set(kind), text))
    for name in names:
        setattr(op, name, types.MethodType(getattr(cls, name), op))
    return op


def _selected_operator(bpy):
    return _operator(bpy, bpy.types.OBJECT_OT_bake_displaced_normals_selected,
                     ("invoke", "modal", "execute", "_begin", "_end", "_advance", "_step", "_unguard"))


def _event(kind):
    return types.SimpleNamespace(type=kind)


def test_modal_bake_runs_on_timer_events(bpy, monkeypatch):
    from displaced_normals.operators import bake_displaced_normals as module
    obj = add_sphere(bpy)
    props = bpy.context.scene.displaced_normals
    props.width, props.height = 256, 128
    ctx, op = _Context(bpy), _operator(bpy)
    monkeypatch.setattr(module, "synchronous", lambda context: False)
    assert op.invoke(ctx, _event('LEFTMOUSE')) == {'RUNNING_MODAL'}
    assert ctx.window_manager.timers == 1 and ctx.window_manager.handlers == 1
    assert "Esc to cancel" in ctx.workspace.status[-1]
    assert op.modal(ctx, _event('MOUSEMOVE')) == {'PASS_THROUGH'}
    result, ticks = {'RUNNING_MODAL'}, 0
    while result == {'RUNNING_MODAL'}:
        result = op.modal(ctx, _event('TIMER'))
        ticks += 1
        assert ticks < 1000
    assert result == {'FINISHED'}
    assert ctx.window_manager.timers == 0 and ctx.workspace.status[-1] is None
    updates = [p[1] for p in ctx.window_manager.progress if p[0] == "update"]
    assert updates and updates[-1] == 1000 and updates == sorted(updates)
    image = bpy.data.images[f"{obj.name}_displaced_normal"]
    assert tuple(image.size) == (256, 128)
    assert any("Baked" in text for kinds, text in op.reports if 'INFO' in kinds)


def test_escape_cancels_and_keeps_the_previous_image(bpy, monkeypatch):
    from displaced_normals.operators import bake_displaced_normals as module
    obj = add_sphere(bpy)
    props = bpy.context.scene.displaced_normals
    props.width = props.height = 64
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    image = bpy.data.images[f"{obj.name}_displaced_normal"]
    before = image_rgb(image).copy()
    # big enough that one timer event (a 50 ms slice) cannot finish it
    props.expression, props.width, props.height = "0.05 * sin(30 * u)", 2048, 2048
    ctx, op = _Context(bpy), _operator(bpy)
    monkeypatch.setattr(module, "synchronous", lambda context: False)
    assert op.invoke(ctx, _event('LEFTMOUSE')) == {'RUNNING_MODAL'}
    assert op.modal(ctx, _event('TIMER')) == {'RUNNING_MODAL'}  # under way
    assert op.modal(ctx, _event('ESC')) == {'CANCELLED'}
    assert ctx.window_manager.timers == 0 and ctx.workspace.status[-1] is None
    assert tuple(image.size) == (64, 64) and np.array_equal(image_rgb(image), before)
    assert any("cancelled" in text for kinds, text in op.reports if 'WARNING' in kinds)


def test_modal_start_refuses_bad_input(bpy, monkeypatch):
    from displaced_normals.operators import bake_displaced_normals as module
    add_sphere(bpy)
    bpy.context.scene.displaced_normals.expression = "Px +"
    ctx, op = _Context(bpy), _operator(bpy)
    monkeypatch.setattr(module, "synchronous", lambda context: False)
    assert op.invoke(ctx, _event('LEFTMOUSE')) == {'CANCELLED'}
    assert ctx.window_manager.timers == 0
    assert any("Syntax error" in text for kinds, text in op.reports if 'ERROR' in kinds)


def test_deleting_the_object_stops_the_modal_bake(bpy, monkeypatch):
    from displaced_normals.operators import bake_displaced_normals as module
    obj = add_sphere(bpy)
    props = bpy.context.scene.displaced_normals
    props.width = props.height = 2048
    ctx, op = _Context(bpy), _operator(bpy)
    monkeypatch.setattr(module, "synchronous", lambda context: False)
    assert op.invoke(ctx, _event('LEFTMOUSE')) == {'RUNNING_MODAL'}
    assert op.modal(ctx, _event('TIMER')) == {'RUNNING_MODAL'}
    name = obj.name
    bpy.data.objects.remove(obj)
    assert op.modal(ctx, _event('TIMER')) == {'CANCELLED'}
    assert ctx.window_manager.timers == 0
    assert f"{name}_displaced_normal" not in bpy.data.images
    assert any("deleted" in text for kinds, text in op.reports if 'ERROR' in kinds)


def test_every_source_bakes_modally_where_an_event_loop_runs(bpy, monkeypatch):
    """Expressions, node groups and materials (by their Geometry Nodes twins, or by Cycles: an
    Image Texture has no twin) bake modally in the interface, Bake Selected too; in one go
    where no event loop runs."""
    from displaced_normals.operators import bake_displaced_normals as module

    from helpers import enable_cycles
    enable_cycles(bpy)
    twinned, cycled = _material_object(bpy, "Rock"), _material_object(bpy, "Painted", image=True)
    props = bpy.context.scene.displaced_normals
    for loop in (True, False):
        monkeypatch.setattr(module, "no_event_loop", lambda context, loop=loop: not loop)
        for source, active in (('EXPRESSION', twinned), ('NODE_GROUP', twinned), ('MATERIAL', twinned),
                               ('MATERIAL', cycled)):
            props.source = source
            bpy.context.view_layer.objects.active = active
            assert module.synchronous(_Context(bpy)) is not loop, (source, active.name)
        assert module.synchronous(_Context(bpy), [twinned, cycled]) is not loop


def _material_temporary(bpy):
    """The Cycles evaluation's temporary data-blocks (operators/bridge/material_eval.py)."""
    from displaced_normals.operators.bridge import material_eval
    kinds = (bpy.data.scenes, bpy.data.objects, bpy.data.meshes, bpy.data.images, bpy.data.materials)
    return [d.name for kind in kinds for d in kind if d.name.startswith(material_eval._PREFIX)]


def test_a_cycles_material_bakes_modally_on_small_tiles(bpy, monkeypatch):
    """A material Cycles evaluates bakes modally on tiles of at most INTERACTIVE_TILE texels a
    side (each step one tile: its Cycles bakes of at most a tile and its halo of points), the
    same map as the bake in one go on the default tiles; nothing temporary and no handler is
    left. The steps' wall time is printed (at 2048 the longest measured 0.16 to 0.18 s)."""
    from displaced_normals.core.baker import halo_of
    from displaced_normals.operators import bake_displaced_normals as module
    from displaced_normals.operators.bridge import job, material_eval

    from helpers import enable_cycles
    enable_cycles(bpy)
    obj = _material_object(bpy, "Painted", image=True)
    props = bpy.context.scene.displaced_normals
    props.source, props.width, props.height = 'MATERIAL', 512, 512
    calls = []
    real = material_eval.MaterialDisplacement._bake

    def counted(self, points, rows, slots, strict=True):
        calls.append(rows.size)
        return real(self, points, rows, slots, strict)
    monkeypatch.setattr(material_eval.MaterialDisplacement, "_bake", counted)
    monkeypatch.setattr(module, "no_event_loop", lambda context: False)
    ctx, op = _Context(bpy), _operator(bpy)
    assert op.invoke(ctx, _event('LEFTMOUSE')) == {'RUNNING_MODAL'}
    assert _our_handlers(bpy) == 5  # the guard watches the material and its image too
    result, steps, largest = {'RUNNING_MODAL'}, [], 0
    while result == {'RUNNING_MODAL'}:
        calls.clear()
        t0 = time.perf_counter()
        result = op.modal(ctx, _event('TIMER'))
        steps.append(time.perf_counter() - t0)
        largest = max([largest, *calls])
        if op._steps is not None and _material_temporary(bpy):
            settings, halo = op._run.settings, halo_of(op._run.settings, op._run.displacement)
        assert len(steps) < 500
    print(f"\n{len(steps)} steps, the longest {max(steps):.3f} s on the wall clock, the largest Cycles bake "
          f"{largest} points")
    assert result == {'FINISHED'}, op.reports
    assert settings.tile == job.INTERACTIVE_TILE and len(steps) >= (512 // job.INTERACTIVE_TILE) ** 2
    assert 0 < largest <= (job.INTERACTIVE_TILE + 2 * halo) ** 2
    assert _material_temporary(bpy) == [] and _our_handlers(bpy) == 0
    modal = image_rgb(bpy.data.images[f"{obj.name}_displaced_normal"]).copy()
    monkeypatch.setattr(module, "no_event_loop", lambda context: True)
    calls.clear()
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    assert max(calls) > (job.INTERACTIVE_TILE + 2 * halo) ** 2  # the default tiles in one go
    assert np.array_equal(image_rgb(bpy.data.images[f"{obj.name}_displaced_normal"]), modal)


def test_an_edit_of_the_material_its_image_or_an_undo_stops_a_cycles_material_bake(bpy, monkeypatch):
    """A material Cycles evaluates: an edit of it or of the image it reads stops the bake at its
    next event, an undo before the action; the previous image unchanged, nothing temporary
    left."""
    from displaced_normals.operators import bake_displaced_normals as module

    from helpers import enable_cycles
    enable_cycles(bpy)
    obj = _material_object(bpy, "Painted", image=True)
    material = obj.data.materials[0]
    props = bpy.context.scene.displaced_normals
    props.source, props.width, props.height = 'MATERIAL', 64, 64
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    image = bpy.data.images[f"{obj.name}_displaced_normal"]
    before = image_rgb(image).copy()
    props.width = props.height = 1024
    colours = bpy.data.images["Painted colours"]
    monkeypatch.setattr(module, "no_event_loop", lambda context: False)
    edits = (lambda: setattr(material.node_tree.nodes["Displacement"].inputs["Scale"], "default_value", 0.2),
             lambda: (colours.pixels.foreach_set(np.full(len(colours.pixels), 0.5, dtype=np.float32)),
                      colours.update_tag()),
             lambda: [fn(bpy.context.scene, None) for fn in list(bpy.app.handlers.undo_pre)])
    for edit, said in zip(edits, ("edit of the material 'Painted'", "edit of the image 'Painted colours'",
                                  "an undo")):
        ctx, op = _Context(bpy), _operator(bpy)
        assert op.invoke(ctx, _event('LEFTMOUSE')) == {'RUNNING_MODAL'}
        assert op.modal(ctx, _event('TIMER')) == {'RUNNING_MODAL'}
        assert _material_temporary(bpy)
        edit()
        bpy.context.evaluated_depsgraph_get()  # (the interface's next redraw evaluates it)
        result, ticks = {'RUNNING_MODAL'}, 0
        while result == {'RUNNING_MODAL'} and ticks < 5:
            result, ticks = op.modal(ctx, _event('TIMER')), ticks + 1
        assert result == {'CANCELLED'}, (said, ticks)
        assert _material_temporary(bpy) == [] and _our_handlers(bpy) == 0
        warnings = [text for kinds, text in op.reports if 'WARNING' in kinds]
        assert len(warnings) == 1 and said in warnings[0], warnings
        assert tuple(image.size) == (64, 64) and np.array_equal(image_rgb(image), before)


def _material_object(bpy, name, image=False):
    """A sphere with a material of a Noise Texture into a Displacement node (and an Image
    Texture's colour into its Scale: Cycles then evaluates it)."""
    from displaced_normals.operators.bridge.compat import material_node_tree
    obj = add_sphere(bpy, name=name)
    material = bpy.data.materials.new(name)
    nt = material_node_tree(material)
    out = next(n for n in nt.nodes if n.bl_idname == 'ShaderNodeOutputMaterial')
    noise = nt.nodes.new('ShaderNodeTexNoise')
    noise.inputs["Scale"].default_value = 6.0
    disp = nt.nodes.new('ShaderNodeDisplacement')
    disp.space = 'OBJECT'
    disp.inputs["Scale"].default_value = 0.05
    nt.links.new(noise.outputs["Fac"], disp.inputs["Height"])
    nt.links.new(disp.outputs[0], out.inputs["Displacement"])
    if image:
        texture = nt.nodes.new('ShaderNodeTexImage')
        texture.image = bpy.data.images.new(name + " colours", 4, 4)
        nt.links.new(texture.outputs["Color"], disp.inputs["Scale"])
    obj.data.materials.append(material)
    return obj


def _material_scene(bpy, size):
    """A sphere with a material its twin evaluates, its map baked once at 64 x 64 (the previous
    image); then ``size``: (object, material, the image, its pixels)."""
    from helpers import enable_cycles
    enable_cycles(bpy)
    obj = _material_object(bpy, "Rock")
    props = bpy.context.scene.displaced_normals
    props.source = 'MATERIAL'
    props.width = props.height = 64
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    image = bpy.data.images[f"{obj.name}_displaced_normal"]
    props.width = props.height = size
    return obj, obj.data.materials[0], image, image_rgb(image).copy()


def _twin_temporary(bpy):
    from displaced_normals.operators.bridge import material_twin
    return _temporary(bpy) + [g.name for g in bpy.data.node_groups if g.name.startswith(material_twin._PREFIX)]


def test_an_edit_of_the_material_or_an_undo_stops_a_twinned_material_bake(bpy, monkeypatch):
    """An edit of the material (a node's value, or a node group inside it) stops the bake at
    its next event; an undo before the action; nothing changed either way."""
    from displaced_normals.operators import bake_displaced_normals as module
    obj, material, image, before = _material_scene(bpy, 1024)
    inner = bpy.data.node_groups.new("Inner", 'ShaderNodeTree')
    inner.interface.new_socket("Value", in_out='OUTPUT', socket_type='NodeSocketFloat')
    value = inner.nodes.new('ShaderNodeValue')
    value.outputs[0].default_value = 6.0
    inner.links.new(value.outputs[0], inner.nodes.new('NodeGroupOutput').inputs[0])
    node = material.node_tree.nodes.new('ShaderNodeGroup')
    node.node_tree = inner
    material.node_tree.links.new(node.outputs[0], material.node_tree.nodes["Noise Texture"].inputs["Scale"])
    monkeypatch.setattr(module, "no_event_loop", lambda context: False)
    edits = (lambda: setattr(material.node_tree.nodes["Displacement"].inputs["Scale"], "default_value", 0.2),
             lambda: setattr(value.outputs[0], "default_value", 3.0),
             lambda: [fn(bpy.context.scene, None) for fn in list(bpy.app.handlers.undo_pre)])
    for edit, said in zip(edits, ("edit of the material 'Rock'", "edit of the material 'Rock'", "an undo")):
        ctx, op = _Context(bpy), _operator(bpy)
        assert op.invoke(ctx, _event('LEFTMOUSE')) == {'RUNNING_MODAL'}
        assert op.modal(ctx, _event('TIMER')) == {'RUNNING_MODAL'}
        assert _twin_temporary(bpy)
        edit()
        # as the interface evaluates the file after an edit (a compiled twin's bake evaluates
        # nothing of Blender's meanwhile)
        bpy.context.evaluated_depsgraph_get().update()
        result, ticks = {'RUNNING_MODAL'}, 0
        while result == {'RUNNING_MODAL'} and ticks < 5:
            result, ticks = op.modal(ctx, _event('TIMER')), ticks + 1
        assert result == {'CANCELLED'}, ticks
        assert _twin_temporary(bpy) == [] and _our_handlers(bpy) == 0
        warnings = [text for kinds, text in op.reports if 'WARNING' in kinds]
        assert len(warnings) == 1 and said in warnings[0], warnings
        assert tuple(image.size) == (64, 64) and np.array_equal(image_rgb(image), before)


def _temporary(bpy):
    """The node-group evaluation's temporary data-blocks (operators/bridge/node_eval.py)."""
    from displaced_normals.operators.bridge import node_eval
    return ([o.name for o in bpy.data.objects if o.name.startswith(node_eval._PREFIX)]
            + [m.name for m in bpy.data.meshes if m.name.startswith(node_eval._PREFIX)]
            + [g.name for g in bpy.data.node_groups if g.name.startswith(node_eval._PREFIX)])


def _our_handlers(bpy):
    from displaced_normals.operators.bridge import guard
    names = [name for name, _ in guard._ACTIONS] + ["depsgraph_update_post"]
    return sum(1 for name in names for fn in getattr(bpy.app.handlers, name) if fn.__module__ == guard.__name__)


def _blender_group(name="Wave"):
    """The starter group with its noise in 4D (W 0): a group Blender evaluates, on the
    temporary data-blocks the guard watches (a 4D noise has no compiled twin)."""
    from displaced_normals.operators.bridge.node_eval import new_displacement_group
    group = new_displacement_group(name)
    group.nodes["Noise Texture"].noise_dimensions = '4D'
    return group


def _node_group_scene(bpy, size, group=None):
    """The sphere with a group Blender evaluates (or ``group``), its map baked once at 64 x 64
    (the previous image); then ``size``: (object, group, the image, its pixels)."""
    obj = add_sphere(bpy)
    group = group or _blender_group()
    props = bpy.context.scene.displaced_normals
    props.source, props.node_group = 'NODE_GROUP', group
    props.width = props.height = 64
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    image = bpy.data.images[f"{obj.name}_displaced_normal"]
    props.width = props.height = size
    return obj, group, image, image_rgb(image).copy()


@pytest.mark.parametrize("scene", ["node group", "material"])
def test_a_node_group_or_twinned_material_bakes_modally_with_short_steps(bpy, monkeypatch, scene):
    """At 2048, no step of the modal bake holds the interpreter longer than 0.25 s (its main
    thread's CPU time: the group, or the material's Geometry Nodes twin, is evaluated on it
    between events); the map is the synchronous bake's; nothing temporary and no handler is
    left."""
    from displaced_normals.operators import bake_displaced_normals as module
    obj, _, image, _ = (_node_group_scene if scene == "node group" else _material_scene)(bpy, 2048)
    monkeypatch.setattr(module, "no_event_loop", lambda context: False)
    ctx, op = _Context(bpy), _operator(bpy)
    assert op.invoke(ctx, _event('LEFTMOUSE')) == {'RUNNING_MODAL'}
    assert _our_handlers(bpy) == 5
    result, steps = {'RUNNING_MODAL'}, []
    while result == {'RUNNING_MODAL'}:
        t0 = time.thread_time()
        result = op.modal(ctx, _event('TIMER'))
        steps.append(time.thread_time() - t0)
        assert len(steps) < 2000
    print(f"\n{len(steps)} steps, the longest {max(steps):.3f} s of CPU")
    assert result == {'FINISHED'} and len(steps) > 10
    assert max(steps) <= 0.25
    assert _twin_temporary(bpy) == [] and _our_handlers(bpy) == 0
    modal = image_rgb(image).copy()
    monkeypatch.setattr(module, "no_event_loop", lambda context: True)
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    assert np.array_equal(image_rgb(bpy.data.images[f"{obj.name}_displaced_normal"]), modal)


def test_a_group_baked_by_its_twin_is_modal_and_its_edit_stops_it(bpy, monkeypatch):
    """The starter group (its compiled twin, no temporary data-block) bakes modally in short
    steps, as an expression does; an edit of the group during the bake stops it at its next
    event, the previous image unchanged."""
    from displaced_normals.operators import bake_displaced_normals as module
    from displaced_normals.operators.bridge.node_eval import new_displacement_group
    obj, group, image, before = _node_group_scene(bpy, 2048, new_displacement_group("Twin"))
    monkeypatch.setattr(module, "no_event_loop", lambda context: False)
    ctx, op = _Context(bpy), _operator(bpy)
    assert op.invoke(ctx, _event('LEFTMOUSE')) == {'RUNNING_MODAL'}
    steps = []
    for _ in range(3):
        t0 = time.thread_time()
        assert op.modal(ctx, _event('TIMER')) == {'RUNNING_MODAL'}
        steps.append(time.thread_time() - t0)
    assert _temporary(bpy) == [] and max(steps) <= 0.25
    group.nodes["Noise Texture"].inputs["Scale"].default_value = 3.0
    bpy.context.evaluated_depsgraph_get().update()  # as the interface evaluates it after an edit
    result, ticks = {'RUNNING_MODAL'}, 0
    while result == {'RUNNING_MODAL'} and ticks < 5:
        result, ticks = op.modal(ctx, _event('TIMER')), ticks + 1
    assert result == {'CANCELLED'}, ticks
    warnings = [text for kinds, text in op.reports if 'WARNING' in kinds]
    assert len(warnings) == 1 and "an edit of the node group 'Twin'" in warnings[0]
    assert tuple(image.size) == (64, 64) and np.array_equal(image_rgb(image), before)
    assert _our_handlers(bpy) == 0


@pytest.mark.parametrize("handler,action", [("undo_pre", "an undo"), ("redo_pre", "a redo"),
                                            ("load_pre", "a file load"), ("save_pre", "a file save")])
def test_undo_redo_load_and_save_stop_a_node_group_bake_first(bpy, monkeypatch, handler, action):
    """Blender calls these handlers before the action (the bpy module has no undo of its own to
    call: the handlers are called as Blender would): the bake stops there and then (its
    temporary data-blocks removed, so that the action sees the file as it was); the operator
    ends at its next event with one warning, the previous image unchanged."""
    from displaced_normals.operators import bake_displaced_normals as module
    obj, group, image, before = _node_group_scene(bpy, 1024)
    monkeypatch.setattr(module, "no_event_loop", lambda context: False)
    ctx, op = _Context(bpy), _operator(bpy)
    assert op.invoke(ctx, _event('LEFTMOUSE')) == {'RUNNING_MODAL'}
    assert op.modal(ctx, _event('TIMER')) == {'RUNNING_MODAL'}
    assert _temporary(bpy)  # under way: the group is evaluated on them
    for fn in list(getattr(bpy.app.handlers, handler)):
        fn(bpy.context.scene, None)
    assert _temporary(bpy) == []
    assert op.modal(ctx, _event('MOUSEMOVE')) == {'CANCELLED'}
    assert ctx.window_manager.timers == 0 and ctx.workspace.status[-1] is None and _our_handlers(bpy) == 0
    warnings = [text for kinds, text in op.reports if 'WARNING' in kinds]
    assert len(warnings) == 1 and action in warnings[0] and "unchanged" in warnings[0]
    assert tuple(image.size) == (64, 64) and np.array_equal(image_rgb(image), before)


def test_a_real_save_and_load_during_a_node_group_bake(bpy, monkeypatch, tmp_path):
    """A real save during the bake writes a file without its temporary data-blocks and stops
    it; a real load stops it too, and Blender drops the guard's handlers with the old file."""
    from displaced_normals.operators import bake_displaced_normals as module
    obj, group, image, before = _node_group_scene(bpy, 1024)
    monkeypatch.setattr(module, "no_event_loop", lambda context: False)
    ctx, op = _Context(bpy), _operator(bpy)
    assert op.invoke(ctx, _event('LEFTMOUSE')) == {'RUNNING_MODAL'}
    assert op.modal(ctx, _event('TIMER')) == {'RUNNING_MODAL'} and _temporary(bpy)
    saved = tmp_path / "saved.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(saved), copy=True)
    assert _temporary(bpy) == []
    assert op.modal(ctx, _event('TIMER')) == {'CANCELLED'} and _our_handlers(bpy) == 0
    assert any("a file save" in text for kinds, text in op.reports if 'WARNING' in kinds)
    copy = tmp_path / "copy.blend"
    copy.write_bytes(saved.read_bytes())
    with bpy.data.libraries.load(str(copy)) as (data, _):
        names = list(data.objects) + list(data.meshes) + list(data.node_groups)
    assert "Wave" in names and not [n for n in names if n.startswith(".dnb")]
    ctx, op = _Context(bpy), _operator(bpy)
    assert op.invoke(ctx, _event('LEFTMOUSE')) == {'RUNNING_MODAL'}
    assert op.modal(ctx, _event('TIMER')) == {'RUNNING_MODAL'} and _temporary(bpy)
    bpy.ops.wm.open_mainfile(filepath=str(saved))
    assert _temporary(bpy) == [] and _our_handlers(bpy) == 0
    assert op.modal(ctx, _event('TIMER')) == {'CANCELLED'}
    assert any("a file load" in text for kinds, text in op.reports if 'WARNING' in kinds)


def test_an_edit_of_the_group_stops_the_bake(bpy, monkeypatch):
    """An edit of the group (or of a group inside it) during the bake: the map would be half of
    each; the bake stops at its next event, nothing changed."""
    from displaced_normals.operators import bake_displaced_normals as module
    obj, group, image, before = _node_group_scene(bpy, 1024)
    inner = bpy.data.node_groups.new("Inner", 'GeometryNodeTree')
    inner.interface.new_socket("Value", in_out='OUTPUT', socket_type='NodeSocketFloat')
    value = inner.nodes.new('ShaderNodeValue')
    out = inner.nodes.new('NodeGroupOutput')
    inner.links.new(value.outputs[0], out.inputs[0])
    node = group.nodes.new('GeometryNodeGroup')
    node.node_tree = inner
    monkeypatch.setattr(module, "no_event_loop", lambda context: False)
    for edit in (lambda: setattr(group.nodes["Noise Texture"].inputs["Scale"], "default_value", 3.0),
                 lambda: setattr(value.outputs[0], "default_value", 0.5)):
        ctx, op = _Context(bpy), _operator(bpy)
        assert op.invoke(ctx, _event('LEFTMOUSE')) == {'RUNNING_MODAL'}
        assert op.modal(ctx, _event('TIMER')) == {'RUNNING_MODAL'}
        edit()
        result, ticks = {'RUNNING_MODAL'}, 0
        while result == {'RUNNING_MODAL'} and ticks < 5:
            result, ticks = op.modal(ctx, _event('TIMER')), ticks + 1
        assert result == {'CANCELLED'}, ticks
        assert _temporary(bpy) == [] and _our_handlers(bpy) == 0
        warnings = [text for kinds, text in op.reports if 'WARNING' in kinds]
        assert len(warnings) == 1 and "edit of the node group 'Wave'" in warnings[0]
        assert tuple(image.size) == (64, 64) and np.array_equal(image_rgb(image), before)


def test_deleting_the_object_stops_a_node_group_bake(bpy, monkeypatch):
    from displaced_normals.operators import bake_displaced_normals as module
    obj, group, image, before = _node_group_scene(bpy, 1024)
    monkeypatch.setattr(module, "no_event_loop", lambda context: False)
    ctx, op = _Context(bpy), _operator(bpy)
    assert op.invoke(ctx, _event('LEFTMOUSE')) == {'RUNNING_MODAL'}
    assert op.modal(ctx, _event('TIMER')) == {'RUNNING_MODAL'}
    bpy.data.objects.remove(obj)
    assert op.modal(ctx, _event('TIMER')) == {'CANCELLED'}
    assert _temporary(bpy) == [] and _our_handlers(bpy) == 0
    assert any("deleted" in text for kinds, text in op.reports if 'ERROR' in kinds)


def test_an_undo_stops_an_expression_bake_too(bpy, monkeypatch):
    """An expression's bake has no temporary data-blocks, but after an undo its object is
    another: it stops (a save does not stop it)."""
    from displaced_normals.operators import bake_displaced_normals as module
    add_sphere(bpy)
    props = bpy.context.scene.displaced_normals
    props.width = props.height = 2048
    monkeypatch.setattr(module, "no_event_loop", lambda context: False)
    ctx, op = _Context(bpy), _operator(bpy)
    assert op.invoke(ctx, _event('LEFTMOUSE')) == {'RUNNING_MODAL'}
    from displaced_normals.operators.bridge import guard
    assert _our_handlers(bpy) == 3
    assert not any(fn.__module__ == guard.__name__ for fn in bpy.app.handlers.save_pre)
    for fn in list(bpy.app.handlers.save_pre):
        fn(bpy.context.scene, None)
    assert op.modal(ctx, _event('TIMER')) == {'RUNNING_MODAL'}
    for fn in list(bpy.app.handlers.undo_pre):
        fn(bpy.context.scene, None)
    assert op.modal(ctx, _event('TIMER')) == {'CANCELLED'}
    assert any("an undo" in text for kinds, text in op.reports if 'WARNING' in kinds)
    assert _our_handlers(bpy) == 0


def _three_grids(bpy):
    """A, B and C selected; C's UVs lie outside the 0..1 square, so C is refused."""
    objs = [add_grid(bpy, cuts=2, name=n) for n in "ABC"]
    move_uvs_raw(objs[2], 5.0, 0.0)
    for obj in objs:
        obj.select_set(True)
    return objs


def _tick(op, ctx, until):
    """Timer events until ``until()`` holds; the last result."""
    for _ in range(2000):
        result = op.modal(ctx, _event('TIMER'))
        if result != {'RUNNING_MODAL'} or until():
            return result
    raise AssertionError("the modal bake did not get there")


def test_modal_bake_selected_reports_progress_per_object(bpy, tmp_path, monkeypatch):
    from displaced_normals.operators import bake_selected as module
    from displaced_normals.operators.bridge import status
    monkeypatch.setattr(module.single, "synchronous", lambda context, objects=None: False)
    _three_grids(bpy)
    props = bpy.context.scene.displaced_normals
    props.width, props.height, props.filepath = 256, 128, str(tmp_path / "m_{object}.png")
    ctx, op = _Context(bpy), _selected_operator(bpy)
    assert op.invoke(ctx, _event('LEFTMOUSE')) == {'RUNNING_MODAL'}
    assert ctx.window_manager.timers == 1 and ctx.window_manager.handlers == 1
    assert op.modal(ctx, _event('MOUSEMOVE')) == {'PASS_THROUGH'}
    assert _tick(op, ctx, lambda: False) == {'FINISHED'}
    assert ctx.window_manager.timers == 0 and ctx.workspace.status[-1] is None
    lines = [t for t in ctx.workspace.status if t]
    assert lines[0] == "Baking displaced normals: A (1 of 3)... (Esc to cancel)"
    assert any(t.startswith("Baking displaced normals: B (2 of 3)") for t in lines)
    updates = [p[1] for p in ctx.window_manager.progress if p[0] == "update"]
    assert updates == sorted(updates) and updates[-1] == 1000
    assert any(333 <= u < 667 for u in updates)  # B's share of the bar
    assert sorted(os.listdir(tmp_path)) == ["m_A.png", "m_B.png"]
    assert tuple(bpy.data.images["B_displaced_normal"].size) == (256, 128)
    assert "C_displaced_normal" not in bpy.data.images
    assert ({'INFO'}, "Baked 2 of 3 objects; failed: C") in op.reports
    assert any(kinds == {'WARNING'} and text.startswith("C: The UV map covers no texel") for kinds, text in op.reports)
    assert any(w.startswith("C: the UV map covers no texel") for w in status.warnings(bpy.context.scene))


def test_modal_bake_selected_of_materials_cycles_evaluates(bpy, monkeypatch):
    """Bake Selected of two objects whose material Cycles evaluates: modal, each on the small
    tiles and guarded by its own material, both maps the headless bake's, nothing temporary
    and no handler left."""
    from displaced_normals.operators import bake_displaced_normals as single
    from displaced_normals.operators.bridge import job

    from helpers import enable_cycles
    enable_cycles(bpy)
    objects = [_material_object(bpy, name, image=True) for name in ("Painted", "Stained")]
    objects[1].location.x = 3.0
    for obj in objects:
        obj.select_set(True)
    props = bpy.context.scene.displaced_normals
    props.source, props.width, props.height = 'MATERIAL', 256, 256
    monkeypatch.setattr(single, "no_event_loop", lambda context: False)
    ctx, op = _Context(bpy), _selected_operator(bpy)
    assert op.invoke(ctx, _event('LEFTMOUSE')) == {'RUNNING_MODAL'}
    tiles, guarded = set(), set()

    def watch():
        if op._run is not None and op._steps is not None:
            tiles.add(op._run.settings.tile)
            guarded.add(op._run.obj.name if _our_handlers(bpy) == 5 else None)
        return False
    assert _tick(op, ctx, watch) == {'FINISHED'}, op.reports
    assert ({'INFO'}, "Baked 2 of 2 objects") in op.reports
    assert tiles == {job.INTERACTIVE_TILE} and guarded == {"Painted", "Stained"}
    assert _material_temporary(bpy) == [] and _our_handlers(bpy) == 0
    modal = [image_rgb(bpy.data.images[f"{o.name}_displaced_normal"]).copy() for o in objects]
    monkeypatch.setattr(single, "no_event_loop", lambda context: True)
    assert bpy.ops.object.bake_displaced_normals_selected() == {'FINISHED'}
    for obj, pixels in zip(objects, modal):
        assert np.array_equal(image_rgb(bpy.data.images[f"{obj.name}_displaced_normal"]), pixels), obj.name


def test_escape_in_bake_selected_keeps_the_finished_objects(bpy, tmp_path, monkeypatch):
    from displaced_normals.operators import bake_selected as module
    monkeypatch.setattr(module.single, "synchronous", lambda context, objects=None: False)
    a, b, c = _three_grids(bpy)
    props = bpy.context.scene.displaced_normals
    props.width = props.height = 32
    props.filepath = str(tmp_path / "m_{object}.exr")
    assert bpy.ops.object.bake_displaced_normals_selected() == {'FINISHED'}  # A and B at 32x32
    image_b = bpy.data.images["B_displaced_normal"]
    before_b, file_b = image_rgb(image_b).copy(), (tmp_path / "m_B.exr").read_bytes()
    before_a = image_rgb(bpy.data.images["A_displaced_normal"]).copy()
    # big enough that B cannot be finished within one timer event (a 50 ms slice)
    props.expression, props.width, props.height = "0.05 * sin(30 * u)", 1536, 1536
    ctx, op = _Context(bpy), _selected_operator(bpy)
    assert op.invoke(ctx, _event('LEFTMOUSE')) == {'RUNNING_MODAL'}
    _tick(op, ctx, lambda: op._run is not None and op._batch.name == "B")
    assert op.modal(ctx, _event('TIMER')) == {'RUNNING_MODAL'}  # B under way
    assert op.modal(ctx, _event('ESC')) == {'FINISHED'}  # A is baked: an undo step
    assert ctx.window_manager.timers == 0 and ctx.workspace.status[-1] is None
    image_a = bpy.data.images["A_displaced_normal"]
    assert tuple(image_a.size) == (1536, 1536) and not np.array_equal(image_rgb(image_a)[:32, :32], before_a)
    assert tuple(image_b.size) == (32, 32) and np.array_equal(image_rgb(image_b), before_b)
    assert (tmp_path / "m_B.exr").read_bytes() == file_b
    assert sorted(os.listdir(tmp_path)) == ["m_A.exr", "m_B.exr"]  # no temporary left
    assert ({'WARNING'}, "Bake cancelled: 1 baked, 0 failed, 2 cancelled (B, C); the objects baked keep "
                         "their maps") in op.reports


def test_a_file_save_during_bake_selected_of_a_node_group_keeps_the_finished_objects(bpy, tmp_path, monkeypatch):
    """Bake Selected with a node group: modal, guarded per object as a single bake; a save while B
    is under way stops it first (its temporary data-blocks removed), A keeps its new map, B its
    old one."""
    from displaced_normals.operators import bake_selected as module
    monkeypatch.setattr(module.single, "no_event_loop", lambda context: False)
    a, b, c = _three_grids(bpy)
    props = bpy.context.scene.displaced_normals
    props.source, props.node_group = 'NODE_GROUP', _blender_group()
    props.width = props.height = 32
    monkeypatch.setattr(module.single, "no_event_loop", lambda context: True)
    assert bpy.ops.object.bake_displaced_normals_selected() == {'FINISHED'}  # A and B at 32x32
    monkeypatch.setattr(module.single, "no_event_loop", lambda context: False)
    image_b = bpy.data.images["B_displaced_normal"]
    before_b = image_rgb(image_b).copy()
    props.width = props.height = 1024
    ctx, op = _Context(bpy), _selected_operator(bpy)
    assert op.invoke(ctx, _event('LEFTMOUSE')) == {'RUNNING_MODAL'}
    _tick(op, ctx, lambda: op._run is not None and op._batch.name == "B")
    assert op.modal(ctx, _event('TIMER')) == {'RUNNING_MODAL'}  # B under way
    assert _temporary(bpy) and _our_handlers(bpy) == 5
    for fn in list(bpy.app.handlers.save_pre):
        fn(bpy.context.scene, None)
    assert _temporary(bpy) == []
    assert op.modal(ctx, _event('TIMER')) == {'FINISHED'}  # A is baked
    assert _our_handlers(bpy) == 0 and ctx.window_manager.timers == 0
    assert tuple(bpy.data.images["A_displaced_normal"].size) == (1024, 1024)
    assert tuple(image_b.size) == (32, 32) and np.array_equal(image_rgb(image_b), before_b)
    assert ({'WARNING'}, "Bake stopped by a file save during it") in op.reports
    assert any("2 cancelled (B, C)" in text for kinds, text in op.reports if 'WARNING' in kinds)


def test_bake_selected_refusal_starts_nothing(bpy, tmp_path, monkeypatch):
    from displaced_normals.operators import bake_selected as module
    monkeypatch.setattr(module.single, "synchronous", lambda context, objects=None: False)
    _three_grids(bpy)
    bpy.context.scene.displaced_normals.filepath = str(tmp_path / "one.png")
    ctx, op = _Context(bpy), _selected_operator(bpy)
    assert op.invoke(ctx, _event('LEFTMOUSE')) == {'CANCELLED'}
    assert ctx.window_manager.timers == 0 and ctx.window_manager.handlers == 0
    assert op.reports == [({'ERROR'}, "Several objects bake into one file: put {object} in the file name")]
    assert os.listdir(tmp_path) == []


def _cold_cache(tmp_path, monkeypatch):
    """numba's cache told cold (a fresh cache folder for the marker), nothing loaded, the path
    chosen as by default; skips without numba."""
    from displaced_normals.core import compiled
    monkeypatch.setenv("DNB_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("DNB_ACCEL", raising=False)
    compiled.reset()
    if not compiled.cold("bake"):
        pytest.skip(f"no compiled path to warm up: {compiled.describe()}")
    return compiled, tmp_path / "cache" / "kernels"


def test_the_first_interface_bake_after_installing_holds_no_step_long(bpy, tmp_path, monkeypatch):
    """The demo at the defaults (1024 x 1024, the smooth method), the first bake after
    installing: numba's kernels compile in a process of their own while the bake takes the
    numpy path, and neither invoke() nor any timer event holds the interpreter over 0.25 s.
    invoke() reads the mesh (Blender's data, on this thread): its bound is on this thread's CPU
    time, which a loaded machine does not stretch; a timer event's is on the wall clock."""
    from displaced_normals.core.compiled import warm_up
    from displaced_normals.core.expression import PAPER_EXPRESSION
    from displaced_normals.operators import bake_displaced_normals as module
    from displaced_normals.operators.bridge import demo
    compiled, kernels = _cold_cache(tmp_path, monkeypatch)
    demo.build_demo_object(bpy.context)
    props = bpy.context.scene.displaced_normals
    props.expression, props.width, props.height = PAPER_EXPRESSION, demo.DEMO_SIZE, demo.DEMO_SIZE
    monkeypatch.setattr(module, "synchronous", lambda context: False)
    monkeypatch.setattr(module, "in_background", lambda: False)  # the interface's case
    ctx, op = _Context(bpy), _operator(bpy)
    held = []
    try:
        t0, c0 = time.perf_counter(), time.thread_time()
        result = op.invoke(ctx, _event('LEFTMOUSE'))
        start = (time.thread_time() - c0, time.perf_counter() - t0)
        assert result == {'RUNNING_MODAL'}
        assert warm_up.running() and [p.suffix for p in kernels.glob("*.attempt")] == [".attempt"]
        while result == {'RUNNING_MODAL'}:
            # the main thread's CPU time: what the step itself holds the interpreter for (on a
            # loaded machine the wall clock adds the waits for a core, as invoke's does)
            t0, c0 = time.perf_counter(), time.thread_time()
            result = op.modal(ctx, _event('TIMER'))
            held.append((time.thread_time() - c0, time.perf_counter() - t0))
            assert len(held) < 5000
    finally:
        warm_up.stop()
    assert result == {'FINISHED'}
    assert compiled.paths_taken() == ["numpy"]
    assert tuple(bpy.data.images[f"{demo.DEMO_NAME}_displaced_normal"].size) == (demo.DEMO_SIZE, demo.DEMO_SIZE)
    info = [text for kinds, text in op.reports if 'INFO' in kinds]
    assert len(info) == 1 and info[0].endswith("; numba's kernels are compiling in the background for the next bakes")
    assert start[0] <= 0.25, f"invoke: {start[0]:.3f} s of CPU time ({start[1]:.3f} s on the wall clock)"
    assert max(cpu for cpu, _ in held) <= 0.25, sorted(held)[-5:]
    assert len(held) > 10  # the bake took many timer events


def test_background_mode_starts_no_warm_up(bpy, tmp_path, monkeypatch):
    """blender -b, the bpy module, the tests: the first bake after installing takes the numpy
    path and starts no process."""
    from displaced_normals.core.compiled import warm_up
    compiled, kernels = _cold_cache(tmp_path, monkeypatch)
    add_sphere(bpy)
    props = bpy.context.scene.displaced_normals
    props.width = props.height = 512
    assert bpy.ops.object.bake_displaced_normals() == {'FINISHED'}
    assert bpy.ops.object.bake_displaced_normals_selected() == {'FINISHED'}
    assert compiled.paths_taken() == ["numpy", "numpy"]
    assert not warm_up.running() and not kernels.exists()
