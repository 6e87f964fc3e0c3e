"""A Geometry Nodes group's compiled twin: the group read as an expression of the expression
language, when every node it goes through has a twin, so that the bake evaluates it per texel
in its own compiled code, with exact derivatives, instead of Blender evaluating it on a point
mesh (``node_eval``).

The nodes with a twin (each proven against Blender's own evaluation of it in
tests/blender/test_node_twin.py):

- Group Input: Position, Normal and UV (the contract's inputs), other inputs' default values;
- Position; Value; Reroute;
- Noise Texture: 3D, fBM, normalized, its Fac, its Vector linked or the position, its other
  inputs numbers (core.noise: Blender's noise to its 32-bit rounding);
- Math: Add, Subtract, Multiply, Divide by a number other than 0, Multiply Add, Power to a
  whole number, Square Root, Absolute, Minimum, Maximum, Sine, Cosine, with or without Clamp;
- Vector Math: Add, Subtract, Multiply, Scale, Dot Product;
- Separate XYZ, Combine XYZ;
- Blender's implicit conversions between Float and Vector sockets (a float fills the three
  components; a vector read as a float is the average of its components).

Any other node, a muted node or link, or an input of a listed node that varies where the twin
needs a number keeps the whole group on Blender's evaluation, and the panel and the bake's
summary say which node.
"""

from ...core.expression import compile_expression

_MATH = {
    "ADD": lambda a, b, c: f"({a} + {b})",
    "SUBTRACT": lambda a, b, c: f"({a} - {b})",
    "MULTIPLY": lambda a, b, c: f"({a} * {b})",
    "MULTIPLY_ADD": lambda a, b, c: f"({a} * {b} + {c})",
    "ABSOLUTE": lambda a, b, c: f"abs({a})",
    "MINIMUM": lambda a, b, c: f"min({a}, {b})",
    "MAXIMUM": lambda a, b, c: f"max({a}, {b})",
    "SINE": lambda a, b, c: f"sin({a})",
    "COSINE": lambda a, b, c: f"cos({a})",
    # Blender's safe square root: 0 below 0
    "SQRT": lambda a, b, c: f"sqrt(max({a}, 0.0))",
}
_VECTOR_MATH = ("ADD", "SUBTRACT", "MULTIPLY", "SCALE", "DOT_PRODUCT")
_NOISE_INPUTS = ("Scale", "Detail", "Roughness", "Lacunarity", "Distortion")


class Untwinned(Exception):
    """The group has a node without a twin: ``str()`` says which."""


def _number(text):
    """The float of a constant's text, or None for an expression of the texel's values."""
    try:
        return float(text)
    except ValueError:
        return None


def _float_text(value):
    return repr(float(value))


class _Reader:
    """Reads sockets of one group as texts of the expression language: a float as one text, a
    vector as three."""

    def __init__(self, group):
        self.group = group
        self.memo = {}
        self.defaults = {item.name: item for item in group.interface.items_tree
                         if item.item_type == 'SOCKET' and item.in_out == 'INPUT'}

    def input(self, socket, want, implicit=None):
        """The value of input ``socket`` as a 'FLOAT' text or a 'VECTOR' triple of texts."""
        links = [link for link in socket.links if not link.is_muted] if socket.is_linked else []
        if socket.is_linked and not links:
            raise Untwinned(f"a muted link into '{socket.node.name}'")
        if links:
            link = links[0]
            kind, value = self.output(link.from_node, link.from_socket)
        elif implicit is not None:
            kind, value = 'VECTOR', implicit
        else:
            kind, value = self.default(socket)
        return self.convert(kind, value, want, socket)

    def default(self, socket):
        value = socket.default_value
        if socket.type == 'VECTOR':
            return 'VECTOR', tuple(_float_text(c) for c in value)
        if socket.type in ('VALUE', 'INT'):
            return 'FLOAT', _float_text(value)
        raise Untwinned(f"the {socket.type.lower()} input '{socket.name}' of '{socket.node.name}'")

    @staticmethod
    def convert(kind, value, want, socket):
        if kind == want:
            return value
        if want == 'VECTOR':
            return (value, value, value)
        if want == 'FLOAT':
            return f"(({value[0]} + {value[1]} + {value[2]}) / 3.0)"
        raise Untwinned(f"the input '{socket.name}' of '{socket.node.name}'")

    def output(self, node, socket):
        key = (node.name, socket.identifier)
        if key not in self.memo:
            self.memo[key] = self._output(node, socket)
        return self.memo[key]

    def _output(self, node, socket):
        if node.mute:
            raise Untwinned(f"the muted node '{node.name}'")
        kind = node.bl_idname
        method = getattr(self, "_" + kind, None)
        if method is None:
            raise Untwinned(f"the node '{node.name}' ({node.bl_label}) has no compiled twin")
        return method(node, socket)

    def _NodeReroute(self, node, socket):
        want = 'VECTOR' if node.outputs[0].type == 'VECTOR' else 'FLOAT'
        return want, self.input(node.inputs[0], want)

    def _NodeGroupInput(self, node, socket):
        name = socket.name
        if name == "Position":
            return 'VECTOR', ("Px", "Py", "Pz")
        if name == "Normal":
            return 'VECTOR', ("Nx", "Ny", "Nz")
        if name == "UV":
            return 'VECTOR', ("u", "v", "0.0")
        item = self.defaults.get(name)
        if item is None or item.socket_type not in ('NodeSocketFloat', 'NodeSocketVector', 'NodeSocketInt'):
            raise Untwinned(f"the group input '{name}'")
        if item.socket_type == 'NodeSocketVector':
            return 'VECTOR', tuple(_float_text(c) for c in item.default_value)
        return 'FLOAT', _float_text(item.default_value)

    def _GeometryNodeInputPosition(self, node, socket):
        return 'VECTOR', ("Px", "Py", "Pz")

    def _ShaderNodeValue(self, node, socket):
        return 'FLOAT', _float_text(node.outputs[0].default_value)

    def _ShaderNodeTexNoise(self, node, socket):
        if node.noise_dimensions != '3D' or getattr(node, "noise_type", "FBM") != 'FBM':
            raise Untwinned(f"the Noise Texture '{node.name}' ({node.noise_dimensions}, "
                            f"{getattr(node, 'noise_type', 'FBM')}: the twin is 3D fBM)")
        if not getattr(node, "normalize", True):
            raise Untwinned(f"the Noise Texture '{node.name}' without Normalize")
        if socket.identifier != "Fac":
            raise Untwinned(f"the {socket.name} output of the Noise Texture '{node.name}'")
        vector = self.input(node.inputs["Vector"], 'VECTOR', implicit=("Px", "Py", "Pz"))
        settings = []
        for name in _NOISE_INPUTS:
            text = self.input(node.inputs[name], 'FLOAT')
            if _number(text) is None:
                raise Untwinned(f"the {name} of the Noise Texture '{node.name}' varies (the twin needs a number)")
            settings.append(text)
        return 'FLOAT', f"noise({', '.join(vector)}, {', '.join(settings)})"

    def _ShaderNodeMath(self, node, socket):
        op = node.operation
        a, b, c = (self.input(node.inputs[i], 'FLOAT') for i in range(3))
        if op == "DIVIDE":
            divisor = _number(b)
            if divisor is None or divisor == 0.0:
                raise Untwinned(f"the Math node '{node.name}' divides by a value that varies or is 0")
            text = f"({a} / {b})"
        elif op == "POWER":
            exponent = _number(b)
            if exponent is None or exponent != int(exponent):
                raise Untwinned(f"the Math node '{node.name}' raises to a power other than a whole number")
            text = f"pow({a}, {b})"
        elif op in _MATH:
            text = _MATH[op](a, b, c)
        else:
            raise Untwinned(f"the Math node '{node.name}' ({op.replace('_', ' ').title()}) has no compiled twin")
        if node.use_clamp:
            text = f"clamp({text}, 0.0, 1.0)"
        return 'FLOAT', text

    def _ShaderNodeVectorMath(self, node, socket):
        op = node.operation
        if op not in _VECTOR_MATH:
            raise Untwinned(f"the Vector Math node '{node.name}' ({op.replace('_', ' ').title()}) has no compiled twin")
        a = self.input(node.inputs[0], 'VECTOR')
        if op == "SCALE":
            s = self.input(node.inputs["Scale"], 'FLOAT')
            return 'VECTOR', tuple(f"({x} * {s})" for x in a)
        b = self.input(node.inputs[1], 'VECTOR')
        if op == "DOT_PRODUCT":
            return 'FLOAT', f"({a[0]} * {b[0]} + {a[1]} * {b[1]} + {a[2]} * {b[2]})"
        sign = {"ADD": "+", "SUBTRACT": "-", "MULTIPLY": "*"}[op]
        return 'VECTOR', tuple(f"({x} {sign} {y})" for x, y in zip(a, b))

    def _ShaderNodeSeparateXYZ(self, node, socket):
        vector = self.input(node.inputs[0], 'VECTOR')
        return 'FLOAT', vector["XYZ".index(socket.name)]

    def _ShaderNodeCombineXYZ(self, node, socket):
        return 'VECTOR', tuple(self.input(node.inputs[name], 'FLOAT') for name in "XYZ")


def expression_text(group, output):
    """The expression of ``group``'s ``output`` ('Height' or 'Offset'); raises Untwinned."""
    outputs = [n for n in group.nodes if n.bl_idname == 'NodeGroupOutput']
    node = next((n for n in outputs if n.is_active_output), outputs[0] if outputs else None)
    if node is None:
        raise Untwinned("the group has no Group Output node")
    reader = _Reader(group)
    if output == "Height":
        return reader.input(node.inputs[output], 'FLOAT')
    return ", ".join(reader.input(node.inputs[output], 'VECTOR'))


def translate(group, output):
    """(the compiled twin of ``group``, "") or (None, why it has none). The twin is an
    Expression naming the group in ``group`` (which the modal bake's guard watches) and its
    ``evaluation`` for the summary."""
    try:
        expression = compile_expression(expression_text(group, output))
    except Untwinned as exc:
        return None, str(exc)
    except Exception as exc:  # noqa: BLE001 - a group the expression language cannot hold
        return None, f"its expression is refused ({exc})"
    expression.group = group
    expression.evaluation = f"the node group '{group.name}' by its compiled twin"
    return expression, ""


def twin_reason(group, output):
    """Why ``group`` has no compiled twin, or "" when it has one."""
    return translate(group, output)[1]


def twin_of(group, output):
    """The compiled twin of ``group`` (:func:`translate`), or None."""
    return translate(group, output)[0]
