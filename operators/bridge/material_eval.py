"""Displacement from the object's own materials, evaluated by Cycles.

Each face takes its displacement from its material slot: the vector that reaches the
Displacement socket of the Material Output Cycles uses (the active output whose target is
Cycles or All), evaluated as Cycles evaluates it and turned from world into object space.
A face whose material has no displacement, or that has no material, is not displaced. The
material's displacement method (Bump, Displacement, Both) does not matter.

How: Cycles has no call that shades a given point, but it bakes. For each chunk of query
points (any points of the mesh, see ``core.displacement.SurfacePoints``) a throw-away mesh
gets one triangle per point, each laid in UV space on its own texel of a throw-away float
image and carrying the point's values so that the texel's sample lands on them:

- the position: the triangle lies in the point's tangent plane (its face normal is the
  point's shading normal; flat shading, so Cycles' normal is exactly that) and its corners
  are placed so that the sample, at the texel centre, is the point itself;
- every UV map and attribute the materials read, with the point's value at all three
  corners (so the value is exact wherever the texel's sample falls); the UV maps whose
  tangents a node needs (Vector Displacement in Tangent space, Normal Map, Tangent) vary
  across the triangle so that MikkTSpace gives the point's interpolated tangent and sign;
- the object has the original's transform, colour, pass index, texture space and one
  material slot per original slot, so Object, Generated and Normal coordinates, Object
  Info and the world-space conversions match.

A copy of each material with displacement feeds the Displacement socket's vector into an
Emission shader (the displacement itself disconnected, so Cycles does not move the
geometry) and an EMIT bake at one sample (sample 0 is unjittered: the texel centre), into
a float Non-Color image, margin 0, no denoising, reads the vectors back (the image is
filled with alpha -1 first: a texel the bake did not reach is an error, not a value). Blender's bake
rasterizer samples a texel ``(x, y)`` at ``(x + 0.501, y + 0.502)``: the triangles are
centred there, after a first bake of the bake UV map itself has measured it (see
:meth:`MaterialDisplacement._calibrate`). The copies' emission is not sampled as light (no light tree over millions
of triangles). The bake runs in a throw-away scene, so the user's scene, selection,
active object and render settings are never touched; every temporary data-block is
removed by :meth:`MaterialDisplacement.release`, also after a failure or a cancel. What
Blender prints during each Cycles bake is captured (``blender_output``): its reports ("Info:
Baking map saved...") and status lines are dropped, and each distinct warning or error it
logs or reports of a bake that finished becomes one of the bake's warnings.

What reaches the Displacement socket, what it reads of the mesh and which values are
refused before baking (those that depend on more than the point) is read from the node tree
by ``material_inspect``, which the panel also imports.
"""

import bpy
import numpy as np

from ...core.displacement import SurfaceDirection, SurfacePoints
from . import blender_output, material_twin
from .material_inspect import MaterialError, Needs, check_material, cycles_output, displacement_link, slot_materials

_PREFIX = ".dnb_tmp_material"
_BAKE_UV = ".dnb_bake_uv"
# the texel grid of one Cycles bake: 256 texels wide, at most 512 high, keeps the
# rasterizer's float32 texel coordinates (and so the sample's barycentric weights) exact to
# about 3e-5 texel
_SIDE = 256
_ROWS = 512
# Blender's bake rasterizer samples texel (x, y) at (x + 0.501, y + 0.502)
_SAMPLE = (0.501, 0.502)
# how far (texels) the measured sample may be from where the triangles are centred
_SAMPLE_TOLERANCE = 2e-4
# the triangle's extent in texels of the bake image
_TEXEL_SPAN = 0.9
# the triangle's extent in object space, relative to the mesh's size: large enough that
# its float32 corners give a face normal exact to ~1e-6, small enough that the sample's
# barycentric error (~1e-5) moves the point by ~1e-7 of the mesh size
_SPAN = 0.01
# the UV gradient across a triangle of a UV map whose tangents are needed
_UV_SPAN = 0.01
# corner offsets of the triangle in its own plane: the centroid is at the origin
_LOCAL = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]) - 1.0 / 3.0
MATERIAL_KEY = "material_index"
# evaluate by the materials' Geometry Nodes twins where every displaced material has one
# (material_twin); False: always by Cycles
TWINS = True
_BUILT_IN = {"position", "material_index", "sharp_face", "sharp_edge", "normal", "custom_normal"}


# ----------------------------------------------------------------------------- the source

def _default_uv(mesh):
    for layer in mesh.uv_layers:
        if layer.active_render:
            return layer.name
    return mesh.uv_layers.active.name if mesh.uv_layers.active else ""


def _default_color(mesh):
    attrs = getattr(mesh, "color_attributes", None)
    if attrs is None or len(attrs) == 0:
        return ""
    index = attrs.render_color_index
    return attrs[index].name if 0 <= index < len(attrs) else attrs[0].name


def evaluation_of(obj):
    """How the bake would evaluate ``obj``'s materials' displacement, for the panel: 'by
    Geometry Nodes', or 'by Cycles' with the node that keeps a material there."""
    displaced = [m for _, m, d in slot_materials(obj) if d]
    if not displaced:
        return ""
    why = _twin_reason(displaced, _default_uv(obj.data))
    return f"by Cycles: {why}" if why else "by Geometry Nodes"


def _twin_reason(materials, default_uv):
    """Why the first of ``materials`` without a Geometry Nodes twin has none ("'Rock': ..."),
    or "" when all have one."""
    for material in dict.fromkeys(materials):
        why = material_twin.why_not(material, default_uv)
        if why:
            return f"'{material.name}': {why}"
    return ""


def _enable_cycles():
    """Enable the bundled Cycles add-on where it is off; returns True when this did."""
    if "cycles" in bpy.context.preferences.addons:
        return False
    import addon_utils
    addon_utils.enable("cycles", default_set=False)
    if "cycles" not in bpy.context.preferences.addons:
        raise MaterialError("material displacement needs Cycles, which is not available in this Blender")
    return True


class MaterialDisplacement:
    """A displacement source (``core.displacement.Displacement``): the object's materials'
    displacement, evaluated by Cycles. Returns (k, 3) object-space offsets.

    Not thread safe: Cycles' bake operator runs on the thread that started the bake; and
    exclusive: the whole bake runs on that one thread, with no worker or helper thread alive
    (on the bpy of Blender 4.2 and 4.5, Python 3.11, the operator reads the ``temp_override``
    dict without the GIL while another Python thread holds it, and segfaults in
    ``BPY_context_member_get`` when that thread lets it go: 1 bake in 219 with the pipeline's
    seams helper thread beside it, within 6 with a thread calling ``time.sleep(0)``).
    ``corner_data`` lists the mesh data the front end reads into the soup's attributes;
    ``warnings`` what Blender warned of while Cycles evaluated (``blender_output``: its reports,
    log and status lines are kept off the terminal), each once, since ``prepare()``.
    """

    exclusive = True

    def __init__(self, obj):
        if obj is None or obj.type != 'MESH':
            raise MaterialError("material displacement needs a mesh object")
        self.obj = obj
        self.slots = slot_materials(obj)
        displaced = [(i, m) for i, m, d in self.slots if d]
        if not displaced:
            have = [m.name for _, m, _ in self.slots if m is not None]
            where = (f"its materials ({', '.join(dict.fromkeys(have))}) have none" if have
                     else "it has no material")
            raise MaterialError(f"no material of '{obj.name}' has displacement ({where}): link a "
                                "Displacement or Vector Displacement node into the Material Output's "
                                "Displacement socket, or use an expression")
        self.needs = Needs()
        for material in dict.fromkeys(m for _, m in displaced):
            check_material(material, obj, self.needs)
        self.displaced = displaced
        mesh = obj.data
        self.default_uv = _default_uv(mesh)
        uv_names = {self.default_uv if n == "" else n for n in self.needs.uv_maps | self.needs.tangents}
        # an Attribute node may name a UV map
        uv_names |= {n for n in self.needs.attributes if n in mesh.uv_layers}
        self.uv_maps = sorted(n for n in uv_names if n and n in mesh.uv_layers)
        self.tangent_maps = sorted({self.default_uv if n == "" else n for n in self.needs.tangents}
                                   & set(self.uv_maps))
        self.default_color = _default_color(mesh)
        colors = {self.default_color if n == "" else n for n in self.needs.colors}
        names = (colors | self.needs.attributes) - set(self.uv_maps)
        # the throw-away mesh has its own of the built-in ones (the same material indices; the
        # position and face normal the point's at the texel's sample)
        self.attributes = sorted(n for n in names if n and n in mesh.attributes and not n.startswith(".")
                                 and n not in _BUILT_IN)
        if len(self.uv_maps) >= 8:
            raise MaterialError(f"the displacement of '{obj.name}' reads {len(self.uv_maps)} UV maps; "
                                "material baking takes at most 7")
        self.corner_data = ((MATERIAL_KEY, 'MATERIAL', ""),
                            *(("uv:" + n, 'UV', n) for n in self.uv_maps),
                            *(("tangent:" + n, 'TANGENT', n) for n in self.tangent_maps),
                            *(("attribute:" + n, 'ATTRIBUTE', n) for n in self.attributes))
        # every displaced material's Geometry Nodes twin, or why Cycles evaluates them
        self.twin_reason = _twin_reason([m for _, m in displaced], self.default_uv) if TWINS \
            else "the twins are turned off"
        self.by_twins = not self.twin_reason
        # Cycles' bake must run alone (see the class docstring); the twins' evaluation need not
        self.exclusive = not self.by_twins
        self._twins = None
        # every twin compiled (after prepare()): the source is thread safe and has exact derivatives
        self.compiled_twins = False
        self._data = None
        self._enabled_cycles = False
        self.sample = _SAMPLE
        self._calibrated = False
        self.warnings = []

    @property
    def thread_safe(self):
        """Worker threads may call the source once every twin is compiled (numpy and the
        compiled kernels, no Blender call)."""
        return self.compiled_twins

    @property
    def precision(self):
        return "float64" if self.compiled_twins else "float32"

    @property
    def sources(self):
        """The compiled twins (core.compiled.prepare compiles their kernels)."""
        return list((self._twins or {}).values()) if self.compiled_twins else []

    @property
    def derivatives(self):
        """``derivatives(points, directions)`` (core.displacement) once every twin is compiled,
        else None (the bake then differences the values)."""
        return self._derivatives if self.compiled_twins else None

    @property
    def evaluation(self):
        """How the displacement is evaluated, for the bake's summary."""
        if self.by_twins:
            how = ", compiled" if self.compiled_twins else ""
            return f"materials by their Geometry Nodes twins{how}"
        return f"materials by Cycles ({self.twin_reason})"

    # -- temporary data

    def prepare(self):
        """Make the throw-away scene, object, mesh, image and material copies."""
        if self._data is not None or self._twins is not None:
            return
        self.warnings = []
        if self.by_twins:
            try:
                self._prepare_twins()
                return
            except material_twin.Untranslatable as why:
                # a setting the twin could not take (found only in building it): Cycles, as for a
                # node without a twin
                self.by_twins, self.exclusive, self.twin_reason = False, True, str(why)
        self._data = {}
        try:
            self._enabled_cycles = _enable_cycles()
            self._make()
        except BaseException:
            self.release()
            raise

    def _make(self):
        d = self._data
        scene = d["scene"] = bpy.data.scenes.new(_PREFIX + "_scene")
        scene.render.engine = 'CYCLES'
        cycles = scene.cycles
        cycles.device = 'CPU'
        cycles.samples = 1
        cycles.use_denoising = False
        cycles.use_adaptive_sampling = False
        if hasattr(cycles, "use_light_tree"):
            cycles.use_light_tree = False
        scene.render.bake.margin = 0
        scene.render.use_persistent_data = False
        # animated values (keyframed sockets, drivers, image sequences) at the user's frame
        user = bpy.context.scene
        scene.render.fps, scene.render.fps_base = user.render.fps, user.render.fps_base
        scene.frame_start, scene.frame_end = user.frame_start, user.frame_end
        scene.frame_current = user.frame_current
        scene.frame_subframe = user.frame_subframe
        image = d["image"] = bpy.data.images.new(_PREFIX + "_image", _SIDE, _SIDE, alpha=True,
                                                 float_buffer=True)
        image.colorspace_settings.name = 'Non-Color'
        d["calibration"] = _calibration_material(image)
        d["materials"] = {}
        for _, material in self.displaced:
            if material.name not in d["materials"]:
                d["materials"][material.name] = _emission_copy(material, image)
        mesh = d["mesh"] = bpy.data.meshes.new(_PREFIX + "_mesh")
        obj = d["object"] = bpy.data.objects.new(_PREFIX + "_object", mesh)
        scene.collection.objects.link(obj)
        obj.matrix_world = self.obj.matrix_world.copy()
        obj.color = self.obj.color
        obj.pass_index = self.obj.pass_index
        depsgraph = bpy.context.evaluated_depsgraph_get()
        source = self.obj.evaluated_get(depsgraph).data
        self.texspace = (tuple(source.texspace_location), tuple(source.texspace_size))

    def _prepare_twins(self):
        from . import node_eval, node_twin
        self._twins = {}
        try:
            source = self.obj.evaluated_get(bpy.context.evaluated_depsgraph_get()).data
            texspace = (tuple(source.texspace_location), tuple(source.texspace_size))
            for _, material in self.displaced:
                if material.name not in self._twins:
                    group = material_twin.build(material, self.default_uv, texspace)
                    # the twin group's own compiled twin where its nodes have one (node_twin):
                    # an expression with exact derivatives; else Blender evaluates the group
                    evaluator = node_twin.twin_of(group, "Offset")
                    if evaluator is None:
                        evaluator = node_eval.NodeGroupDisplacement(group)
                        evaluator.prepare()
                    self._twins[material.name] = evaluator
            self.compiled_twins = not any(isinstance(e, node_eval.NodeGroupDisplacement)
                                          for e in self._twins.values())
        except BaseException:
            self.release()
            raise

    def release(self):
        """Remove every temporary data-block (safe to call more than once)."""
        twins, self._twins = self._twins, None
        for evaluator in (twins or {}).values():
            # a compiled twin (an expression) holds no data-block of its own but its group
            getattr(evaluator, "release", lambda: None)()
            bpy.data.node_groups.remove(evaluator.group)
        d, self._data = self._data, None
        if d:
            if d.get("object") is not None:
                bpy.data.objects.remove(d["object"])
            if d.get("mesh") is not None:
                bpy.data.meshes.remove(d["mesh"])
            for copy in d.get("materials", {}).values():
                bpy.data.materials.remove(copy)
            if d.get("calibration") is not None:
                bpy.data.materials.remove(d["calibration"])
            if d.get("image") is not None:
                bpy.data.images.remove(d["image"])
            if d.get("scene") is not None:
                bpy.data.scenes.remove(d["scene"])
        if self._enabled_cycles:
            import addon_utils
            addon_utils.disable("cycles", default_set=False)
            self._enabled_cycles = False

    # -- evaluation

    def __call__(self, points):
        """(k, 3) object-space offsets at a ``core.displacement.SurfacePoints`` record."""
        if self._data is None:
            self.prepare()
        k = len(points)
        out = np.zeros((k, 3), dtype=np.float64)
        if k == 0:
            return out
        index, chosen = self._slots_at(points)
        if self.by_twins:
            return self._by_twins(points, chosen, index, out)
        if chosen.size and not self._calibrated:
            self._calibrate(points, chosen[:_SIDE])
        step = _SIDE * _ROWS
        linear = np.array(self.obj.matrix_world, dtype=np.float64)[:3, :3]
        for start in range(0, chosen.size, step):
            rows = chosen[start:start + step]
            # Cycles' displacement is a world-space offset; the bake's is the object's
            world = self._bake(points, rows, index[rows])
            out[rows] = np.linalg.solve(linear, world.T).T
        return out

    def _slots_at(self, points):
        """The material slot of each point, and the points whose slot has displacement."""
        index = np.rint(points.interpolate(MATERIAL_KEY)[:, 0]).astype(np.int64)
        index = np.clip(index, 0, max(len(self.slots) - 1, 0))
        displaced = np.zeros(max(len(self.slots), 1), dtype=bool)
        displaced[[i for i, _ in self.displaced]] = True
        return index, np.flatnonzero(displaced[index])

    def _derivatives(self, points, directions):
        """The offsets (k, 3) and their exact derivatives along ``directions`` by the compiled
        twins, each at the points of its material (each reads the default UV map as its UV:
        its rates those of its corners' UVs along the directions' barycentric rates)."""
        k = len(points)
        values, rates = np.zeros((k, 3)), [np.zeros((k, 3)) for _ in directions]
        if k == 0:
            return values, rates
        index, chosen = self._slots_at(points)
        for slot, material in self.displaced:
            rows = chosen[index[chosen] == slot]
            if rows.size == 0:
                continue
            subset, steps = self._subset(points, rows, directions)
            value, rate = self._twins[material.name].derivatives(subset, steps)
            values[rows] = value
            for a, r in enumerate(rate):
                rates[a][rows] = r
        return values, rates

    def _subset(self, points, rows, directions=()):
        """The points ``rows`` as the twins read them (the default UV map as their UV), and the
        ``directions`` there (the UV's rates those of its corners along the barycentric rates)."""
        uv_key = "uv:" + self.default_uv
        if points.soup is not None and uv_key in points.soup.attributes:
            at = points.soup.attributes[uv_key][points.triangle[rows]]
            uv = np.einsum("kj,kjc->kc", points.barycentric[rows], at, dtype=np.float64)
            moves = [np.einsum("kj,kjc->kc", d.barycentric[rows], at, dtype=np.float64) for d in directions]
        else:
            uv, moves = points.uv[rows], [d.uv[rows] for d in directions]
        subset = SurfacePoints(triangle=points.triangle[rows], barycentric=points.barycentric[rows],
                               position=points.position[rows], normal=points.normal[rows], uv=uv, soup=points.soup)
        steps = [SurfaceDirection(position=d.position[rows], normal=d.normal[rows], uv=move,
                                  barycentric=d.barycentric[rows]) for d, move in zip(directions, moves)]
        return subset, steps

    def _by_twins(self, points, chosen, index, out):
        """The offsets at the points ``chosen`` by their materials' Geometry Nodes twins (each
        reads the default UV map as its UV)."""
        if self._twins is None:
            self.prepare()
        for slot, material in self.displaced:
            rows = chosen[index[chosen] == slot]
            if rows.size:
                out[rows] = self._twins[material.name](self._subset(points, rows)[0])
        return out

    def _calibrate(self, points, rows):
        """Find where Blender's bake samples a texel: bake the bake UV map itself (through the
        extra calibration slot) on a row of triangles, and move the triangles' centres there.
        Blender 4.2 to 5.3 sample ``(x + 0.501, y + 0.502)``; another version that samples
        elsewhere within the triangles is measured and followed, one that misses them refused."""
        calibration = len(self.slots)
        for _ in range(3):
            uv = self._bake(points, rows, np.full(rows.size, calibration), strict=False)[:, :2]
            i = np.arange(rows.size)  # one row of texels: the image is 1 high
            measured = np.stack([uv[:, 0] * _SIDE - i, uv[:, 1]], 1)
            measured = measured[np.isfinite(measured).all(1)]
            if measured.size == 0:
                break
            off = measured - np.asarray(self.sample)
            if np.abs(off).max() < _SAMPLE_TOLERANCE:
                self._calibrated = True
                return
            self.sample = tuple(np.median(measured, axis=0))
        raise MaterialError(f"Cycles' bake did not reach the points where expected (texel samples at "
                            f"{self.sample[0]:.4f}, {self.sample[1]:.4f}?): please report it")

    def _bake(self, points, rows, slots, strict=True):
        """Cycles' values (k, 3) at the points ``rows``, each with the material of its slot.
        A point the bake did not reach is an error, or NaN when not ``strict``."""
        k = rows.size
        mesh = self._build(points, rows, slots)
        d = self._data
        scene, obj, image = d["scene"], d["object"], d["image"]
        height = -(-k // _SIDE)
        if tuple(image.size) != (_SIDE, height):
            image.scale(_SIDE, height)
        # alpha -1 marks texels the bake has not written (it writes alpha 1)
        blank = np.zeros((height * _SIDE, 4), dtype=np.float32)
        blank[:, 3] = -1.0
        image.pixels.foreach_set(blank.ravel())
        layer = scene.view_layers[0]
        obj.select_set(True, view_layer=layer)
        layer.objects.active = obj
        try:
            with blender_output.capture() as printed, \
                    bpy.context.temp_override(scene=scene, view_layer=layer, active_object=obj, object=obj,
                                              selected_objects=[obj], selected_editable_objects=[obj]):
                run_bake()
        except RuntimeError as exc:
            detail = str(exc).strip().splitlines()[-1].removeprefix("Error: ")
            raise MaterialError(f"Cycles could not evaluate the materials' displacement: {detail}") from None
        finally:
            mesh.clear_geometry()
        self._note(printed.notes)
        pixels = np.empty(_SIDE * height * 4, dtype=np.float32)
        image.pixels.foreach_get(pixels)
        pixels = pixels.reshape(-1, 4)[:k]
        reached = pixels[:, 3] == 1.0
        missed = int((~reached).sum())
        if missed and not strict:
            out = pixels[:, :3].astype(np.float64)
            out[~reached] = np.nan
            return out
        if missed:
            raise MaterialError(f"Cycles' bake did not reach {missed} of {k} points (this Blender's bake "
                                "samples texels elsewhere than the material source expects): please report it")
        return pixels[:, :3].astype(np.float64)

    def _note(self, notes):
        """Blender's warnings and errors of a Cycles bake that finished: each a warning of the
        bake, once."""
        for note in notes:
            said = "warned" if note.level == "warning" else "reported an error"
            text = f"{note.source} {said} while evaluating the materials' displacement: {note.message}"
            if text not in self.warnings:
                self.warnings.append(text)

    def _build(self, points, rows, slots):
        """The throw-away mesh of one triangle per point (see the module docstring)."""
        mesh = self._data["mesh"]
        k = rows.size
        P = points.position[rows]
        N = points.normal[rows]
        # the triangle's frame in the point's tangent plane (any: tangents come from the UVs)
        T0 = _perpendicular(N)
        B0 = np.cross(N, T0)
        size = float(np.abs(points.soup.positions).max()) if points.soup is not None else float(np.abs(P).max())
        span = _SPAN * max(size, 1e-6)
        local = _LOCAL
        corners = (P[:, None, :] + span * (local[None, :, 0, None] * T0[:, None, :]
                                           + local[None, :, 1, None] * B0[:, None, :]))
        # written through the attribute API: its foreach_set copies without per-item access
        mesh.vertices.add(3 * k)
        mesh.edges.add(3 * k)
        mesh.loops.add(3 * k)
        mesh.polygons.add(k)
        attrs = mesh.attributes
        attrs["position"].data.foreach_set("vector", corners.astype(np.float32).ravel())
        # corner j of the mesh is vertex j, and starts edge j (j -> the next corner)
        corner = np.arange(3 * k, dtype=np.int32)
        following = corner + 1
        following[2::3] -= 3
        attrs[".corner_vert"].data.foreach_set("value", corner)
        attrs[".corner_edge"].data.foreach_set("value", corner)
        attrs[".edge_verts"].data.foreach_set("value", np.stack([corner, following], 1).ravel())
        mesh.polygons.foreach_set("loop_start", np.arange(0, 3 * k, 3, dtype=np.int32))
        attrs.new("material_index", 'INT', 'FACE').data.foreach_set("value", slots.astype(np.int32))
        # flat: Cycles' normal is then the face normal, exactly the point's
        attrs.new("sharp_face", 'BOOLEAN', 'FACE').data.foreach_set("value", np.ones(k, dtype=bool))
        self._write_uv_maps(mesh, points, rows, (N, T0, B0), span)
        self._write_attributes(mesh, points, rows)
        mesh.use_auto_texspace = False
        mesh.texspace_location, mesh.texspace_size = self.texspace
        if len(mesh.materials) == 0:
            for _, material, _ in self.slots:
                copy = None
                if material is not None:
                    copy = self._data["materials"].get(material.name)
                mesh.materials.append(copy)
            mesh.materials.append(self._data["calibration"])
        mesh.update()
        return mesh

    def _bake_uv(self, k):
        """(k, 3, 2) UVs of the bake map: triangle i on texel (i % SIDE, i // SIDE), centred on
        its sample."""
        height = -(-k // _SIDE)
        i = np.arange(k)
        cx = (i % _SIDE + self.sample[0]) / _SIDE
        cy = (i // _SIDE + self.sample[1]) / height
        bake_uv = np.empty((k, 3, 2))
        bake_uv[..., 0] = cx[:, None] + _TEXEL_SPAN * _LOCAL[None, :, 0] / _SIDE
        bake_uv[..., 1] = cy[:, None] + _TEXEL_SPAN * _LOCAL[None, :, 1] / height
        return bake_uv

    def _write_uv_maps(self, mesh, points, rows, frame, span):
        """The user's UV maps, with their names (the default one the render UV map), and the
        bake's own. ``frame``: the points' (N, T0, B0), each (k, 3)."""
        N, T0, B0 = frame
        k = rows.size
        attrs = mesh.attributes
        bake_uv = self._bake_uv(k)
        for name in self.uv_maps:
            uv = points.interpolate("uv:" + name)[rows] if ("uv:" + name) in points.soup.attributes \
                else np.zeros((k, 2))
            corner_uv = np.repeat(uv[:, None, :], 3, axis=1)
            key = "tangent:" + name
            if name in self.tangent_maps and key in points.soup.attributes:
                tangent = points.interpolate(key)[rows]
                corner_uv = corner_uv + _tangent_offsets(N, T0, B0, tangent, span)
            mesh.uv_layers.new(name=name)
            attrs[name].data.foreach_set("vector", corner_uv.astype(np.float32).ravel())
        mesh.uv_layers.new(name=_BAKE_UV)
        attrs[_BAKE_UV].data.foreach_set("vector", bake_uv.astype(np.float32).ravel())
        for layer in mesh.uv_layers:
            layer.active_render = layer.name == (self.default_uv if self.default_uv in self.uv_maps
                                                 else _BAKE_UV)

    def _write_attributes(self, mesh, points, rows):
        """The attributes the material reads, interpolated at the points, per corner."""
        for name in self.attributes:
            values = points.interpolate("attribute:" + name)[rows]
            _corner_attribute(mesh, name, np.repeat(values[:, None, :], 3, axis=1))
        if self.default_color and self.default_color in self.attributes:
            colors = mesh.color_attributes
            index = next((j for j, a in enumerate(colors) if a.name == self.default_color), -1)
            if index >= 0:
                colors.render_color_index = index
                colors.active_color_index = index


def run_bake():
    """Cycles' EMIT bake of the selected throw-away object into its materials' active image."""
    bpy.ops.object.bake(type='EMIT', margin=0, uv_layer=_BAKE_UV, use_clear=False, target='IMAGE_TEXTURES',
                        use_selected_to_active=False, save_mode='INTERNAL')


def _perpendicular(N):
    """A unit vector perpendicular to each unit normal."""
    axis = np.where(np.abs(N[:, 2:3]) < 0.9, np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]]))
    T = np.cross(axis, N)
    return T / np.linalg.norm(T, axis=1, keepdims=True)


def _tangent_offsets(N, T0, B0, tangent, span):
    """Per-corner UV offsets (k, 3, 2) that make MikkTSpace's tangent of the point's triangle
    the point's interpolated ``tangent`` (k, 4: xyz and bitangent sign)."""
    t = tangent[:, :3] - N * (tangent[:, :3] * N).sum(1, keepdims=True)
    length = np.linalg.norm(t, axis=1, keepdims=True)
    t = np.where(length > 1e-12, t / np.where(length > 0, length, 1), T0)
    sign = np.where(tangent[:, 3] < 0, -1.0, 1.0)
    b = np.cross(N, t)
    # corner j sits at span * (l0 T0 + l1 B0) in the plane: its coordinates along t and b
    offsets = np.empty((N.shape[0], 3, 2))
    for j, (l0, l1) in enumerate(_LOCAL):
        d = l0 * T0 + l1 * B0
        offsets[:, j, 0] = (d * t).sum(1) * _UV_SPAN
        offsets[:, j, 1] = (d * b).sum(1) * _UV_SPAN * sign
    return offsets


_ATTRIBUTE_TYPES = {1: ('FLOAT', "value"), 2: ('FLOAT2', "vector"), 3: ('FLOAT_VECTOR', "vector"),
                    4: ('FLOAT_COLOR', "color")}


def _corner_attribute(mesh, name, values):
    """A corner attribute ``name`` of (k, 3, c) float values."""
    kind, prop = _ATTRIBUTE_TYPES[values.shape[2]]
    attr = mesh.attributes.new(name, kind, 'CORNER')
    attr.data.foreach_set(prop, values.astype(np.float32).ravel())


def _calibration_material(image):
    """A material emitting the bake UV map, its active node the bake image."""
    from .compat import material_node_tree
    material = bpy.data.materials.new(_PREFIX + "_calibration")
    try:
        tree = material_node_tree(material)
        for node in list(tree.nodes):
            tree.nodes.remove(node)
        output = tree.nodes.new('ShaderNodeOutputMaterial')
        uv = tree.nodes.new('ShaderNodeUVMap')
        uv.uv_map = _BAKE_UV
        emission = tree.nodes.new('ShaderNodeEmission')
        tree.links.new(uv.outputs[0], emission.inputs["Color"])
        tree.links.new(emission.outputs[0], output.inputs["Surface"])
        target = tree.nodes.new('ShaderNodeTexImage')
        target.image = image
        tree.nodes.active = target
        material.cycles.emission_sampling = 'NONE'
    except BaseException:
        bpy.data.materials.remove(material)
        raise
    return material


def _emission_copy(material, image):
    """A copy of ``material`` whose Cycles output emits the Displacement socket's vector
    (displacement disconnected) and whose active node is the bake image."""
    copy = material.copy()
    try:
        _wire_emission(copy, image)
    except BaseException:
        bpy.data.materials.remove(copy)
        raise
    return copy


def _wire_emission(copy, image):
    copy.name = _PREFIX + "_" + copy.name
    tree = copy.node_tree
    output = cycles_output(tree)
    link = displacement_link(copy)
    source = link.from_socket
    tree.links.remove(link)
    for socket_name in ("Surface", "Volume"):
        for old in list(output.inputs[socket_name].links):
            tree.links.remove(old)
    emission = tree.nodes.new('ShaderNodeEmission')
    emission.inputs["Strength"].default_value = 1.0
    tree.links.new(source, emission.inputs["Color"])
    tree.links.new(emission.outputs[0], output.inputs["Surface"])
    for node in tree.nodes:
        if node.bl_idname == 'ShaderNodeOutputMaterial' and node != output:
            node.target = 'EEVEE'
    target = tree.nodes.new('ShaderNodeTexImage')
    target.image = image
    tree.nodes.active = target
    for owner in (copy, getattr(copy, "cycles", None)):
        if owner is not None and hasattr(owner, "displacement_method"):
            owner.displacement_method = 'BUMP'
    copy.cycles.emission_sampling = 'NONE'
