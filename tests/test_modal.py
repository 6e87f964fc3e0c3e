"""The modal bake (the interface's path) driven by hand: the bpy module has no event loop, so
the test plays it, sending timer and Esc events to the operator's own invoke() and modal()."""

import types

import numpy as np

from helpers import add_sphere, image_rgb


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
        self.window_manager = _WindowManager(bpy.context.window_manager)
        self.workspace = _Workspace()
        self.window = object()

    def evaluated_depsgraph_get(self):
        return self.bpy.context.evaluated_depsgraph_get()


def _operator(bpy):
    """An object carrying the operator's methods (Blender makes operator instances itself)."""
    cls = bpy.types.OBJECT_OT_bake_displaced_normals
    op = types.SimpleNamespace(reports=[])
    op.report = lambda kind, text: op.reports.append((set(kind), text))
    for name in ("invoke", "modal", "execute", "_start", "_finish", "_end", "_refuse", "_stop"):
        setattr(op, name, types.MethodType(getattr(cls, name), op))
    return op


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


def test_node_group_bakes_run_synchronously(bpy, monkeypatch):
    from displaced_normals.operators import bake_displaced_normals as module
    monkeypatch.setattr(module, "no_event_loop", lambda context: False)
    synchronous = module.synchronous
    ctx = _Context(bpy)
    props = bpy.context.scene.displaced_normals
    props.source = 'EXPRESSION'
    assert not synchronous(ctx)
    props.source = 'NODE_GROUP'
    assert synchronous(ctx)
