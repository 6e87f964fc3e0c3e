"""The expression language's names and operator families (a leaf module): shared by the
language (core.expression, which checks and compiles a text) and its numba emitter
(core.compiled.emit, which writes the compiled path's source from the checked tree).
"""

import ast
import math

# the per-texel names: undisplaced object-space position, unit shading normal, texture coordinates
VARIABLES = ("Px", "Py", "Pz", "Nx", "Ny", "Nz", "u", "v")
CONSTANTS = {"pi": math.pi}
# operators of one precedence, whose left-nested runs are compiled (and emitted) as chains
CHAINS = {ast.Add: "add", ast.Sub: "add", ast.Mult: "mul", ast.Div: "mul"}
