"""Draw a Geometry Nodes group as an SVG picture, the way the node editor lays it out.

    .venv/bin/python tools/draw_group.py docs/node_group.svg        (the starter group)

The bpy module has no user interface to take a screenshot of, so the picture is drawn from
the group itself: its nodes at their locations, their visible sockets, the values of the
unlinked inputs and the links.
"""

import html
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HEADER = 26
ROW = 22
PAD = 40
COLOURS = {"NodeSocketFloat": "#a1a1a1", "NodeSocketVector": "#6363c7", "NodeSocketColor": "#c7c729",
           "NodeSocketGeometry": "#00d6a3", "NodeSocketInt": "#598c5c", "NodeSocketBool": "#cca6d6"}
HEADS = {"GROUP_INPUT": "#3b3b3b", "GROUP_OUTPUT": "#3b3b3b", "TEX_NOISE": "#79461d", "MATH": "#246283"}


def _load():
    sys.path.insert(0, ROOT)
    import bake  # noqa: E402  (the repository's bake.py loads this folder as 'displaced_normals')
    return bake.load_package()


def _value(socket):
    if not hasattr(socket, "default_value") or socket.is_linked:
        return ""
    v = socket.default_value
    try:
        return f"{float(v):.3g}"
    except (TypeError, ValueError):
        return ""


def _visible(sockets):
    return [s for s in sockets if s.enabled and not s.hide]


def layout(group):
    """Node boxes: name -> (x, y, width, height, rows) in SVG coordinates (y down)."""
    boxes = {}
    for node in group.nodes:
        outs = _visible(node.outputs)
        ins = [s for s in _visible(node.inputs) if node.type not in ('GROUP_OUTPUT',) or s.name]
        rows = [("out", s) for s in outs if s.bl_idname != "NodeSocketVirtual"] + \
               [("in", s) for s in ins if s.bl_idname != "NodeSocketVirtual"]
        width = max(150, node.width)
        height = HEADER + ROW * len(rows) + 8
        boxes[node.name] = (node.location.x, -node.location.y, width, height, rows)
    return boxes


def draw(group, path):
    boxes = layout(group)
    xs = [b[0] for b in boxes.values()] + [b[0] + b[2] for b in boxes.values()]
    ys = [b[1] for b in boxes.values()] + [b[1] + b[3] for b in boxes.values()]
    ox, oy = min(xs) - PAD, min(ys) - PAD
    width, height = max(xs) - ox + PAD, max(ys) - oy + PAD
    where = {}
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width:.0f}" height="{height:.0f}" '
             f'viewBox="0 0 {width:.0f} {height:.0f}" font-family="sans-serif" font-size="12">',
             '<rect width="100%" height="100%" fill="#1d1d1d"/>']
    nodes, links = [], []
    for node in group.nodes:
        x, y, w, h, rows = boxes[node.name]
        x, y = x - ox, y - oy
        title = node.label or (node.node_tree.name if node.type == 'GROUP' else node.bl_label)
        if node.type == 'MATH':
            title = node.operation.title()
        head = HEADS.get(node.type, "#3b3b3b")
        nodes.append(f'<rect x="{x:.0f}" y="{y:.0f}" width="{w:.0f}" height="{h:.0f}" rx="5" '
                         'fill="#303030" stroke="#111"/>')
        nodes.append(f'<path d="M{x:.0f},{y + HEADER:.0f} v-{HEADER - 5} q0,-5 5,-5 h{w - 10:.0f} '
                         f'q5,0 5,5 v{HEADER - 5}z" fill="{head}"/>')
        nodes.append(f'<text x="{x + 10:.0f}" y="{y + 17:.0f}" fill="#eee" font-weight="bold">'
                         f'{html.escape(title)}</text>')
        for i, (side, s) in enumerate(rows):
            sy = y + HEADER + ROW * i + ROW / 2 + 4
            colour = COLOURS.get(s.bl_idname.replace("Float", "Float").split("Factor")[0], "#a1a1a1")
            if s.bl_idname.startswith("NodeSocketFloat"):
                colour = COLOURS["NodeSocketFloat"]
            if s.bl_idname.startswith("NodeSocketVector"):
                colour = COLOURS["NodeSocketVector"]
            if side == "out":
                cx = x + w
                nodes.append(f'<text x="{cx - 12:.0f}" y="{sy + 4:.0f}" fill="#ddd" text-anchor="end">'
                             f'{html.escape(s.name)}</text>')
            else:
                cx = x
                label = s.name + (f": {_value(s)}" if _value(s) else "")
                nodes.append(f'<text x="{cx + 12:.0f}" y="{sy + 4:.0f}" fill="#ddd">{html.escape(label)}</text>')
            nodes.append(f'<circle cx="{cx:.0f}" cy="{sy:.0f}" r="5" fill="{colour}" stroke="#111"/>')
            where[(node.name, side, s.identifier)] = (cx, sy)
    for link in group.links:
        a = where.get((link.from_node.name, "out", link.from_socket.identifier))
        b = where.get((link.to_node.name, "in", link.to_socket.identifier))
        if a and b:
            d = max(40, (b[0] - a[0]) / 2)
            links.append(f'<path d="M{a[0]:.0f},{a[1]:.0f} C{a[0] + d:.0f},{a[1]:.0f} {b[0] - d:.0f},{b[1]:.0f} '
                         f'{b[0]:.0f},{b[1]:.0f}" fill="none" stroke="#bbb" stroke-width="2"/>')
    # links over the nodes, so that one passing behind a node is not read as ending there
    parts += nodes + links + ["</svg>"]
    with open(path, "w") as f:
        f.write("\n".join(parts) + "\n")


def main(path):
    import bpy
    package = _load()
    bpy.ops.wm.read_homefile(app_template="")
    package.register()
    try:
        from displaced_normals.operators.bridge.node_eval import new_displacement_group
        draw(new_displacement_group(), path)
        print(f"wrote {path}")
    finally:
        package.unregister()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else os.path.join(ROOT, "docs", "node_group.svg")))
