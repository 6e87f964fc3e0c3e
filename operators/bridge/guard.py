"""What a modal bake of a Geometry Nodes group (or of materials, by their Geometry Nodes twins
or by Cycles) stops for.

The group is evaluated on a temporary object, mesh and wrapper group (``node_eval``) that live
while the bake runs, between the interface's events (a material's twin is such a group too:
``material_twin``). They must not outlive the user's actions
on the file, nor be part of them: an undo or redo would restore a file without them under the
bake's feet, a save would write them, a file load would drop them. And an edit of the group
during the bake would leave a map half of the old group and half of the new. So, while the bake
runs, a :class:`BakeGuard` watches:

- undo, redo, file load and file save: the bake is stopped in the handler itself, before the
  action (its temporary data-blocks removed, its image untouched), and the operator ends at its
  next event;
- an edit of the group, or of a group inside it, or of a material evaluated (by its twin or by
  Cycles) or a group inside it or an image its nodes read (a depsgraph update of one of them
  that the bake's own evaluation did not make): the bake stops at its next event.
"""

import bpy

# the handlers that stop the bake before the action: (handler list name, what the user did)
_ACTIONS = (("undo_pre", "an undo"), ("redo_pre", "a redo"), ("load_pre", "a file load"),
            ("save_pre", "a file save"))


def _walk(tree):
    """Every node of ``tree`` and of the node groups it uses, at any depth, and the pointers of
    those trees (the originals'): (nodes, pointers)."""
    seen, todo, nodes = set(), [tree], []
    while todo:
        tree = todo.pop()
        if tree is None or tree.as_pointer() in seen:
            continue
        seen.add(tree.as_pointer())
        nodes += tree.nodes
        todo += [inner for node in tree.nodes if (inner := getattr(node, "node_tree", None)) is not None]
    return nodes, seen


def groups_inside(group):
    """The group and every node group it uses, at any depth (pointers of the originals)."""
    return _walk(group)[1]


def images_inside(tree):
    """The images the nodes of ``tree`` and of the groups inside it read (Image and
    Environment Texture nodes)."""
    out = {}
    for node in _walk(tree)[0]:
        image = getattr(node, "image", None)
        if isinstance(image, bpy.types.Image):
            out[image.as_pointer()] = image
    return list(out.values())


class BakeGuard:
    """Watches the interface for a modal bake (see the module's docstring) until :meth:`remove`.

    Parameters
    ----------
    stop : callable of no arguments: stops the bake under way (closes its generator, which
        removes its temporary data-blocks); called at most once, from a handler
    group : the node group the bake evaluates (its edits stop the bake), or None
    actions : the names of the handlers of _ACTIONS to watch (None: all)
    materials : the materials the bake evaluates (their edits, and those of the images they
        read, stop the bake)

    Attributes
    ----------
    reason : str, what stopped the bake ("an undo", "an edit of the node group 'Wave'"...), or
        None while nothing has
    """

    def __init__(self, stop, group=None, actions=None, materials=()):
        self.reason = None
        self._acted = False
        self._stop = stop
        # pointer of a watched data-block -> what its edit is called
        self._watched = {}
        for material in materials:
            what = f"an edit of the material '{material.name}'"
            self._watched[material.as_pointer()] = what
            if material.node_tree is not None:
                trees = groups_inside(material.node_tree)
                self._watched.update(dict.fromkeys(trees, what))
                # the images its nodes read (Cycles reads them at each of its bakes)
                for image in images_inside(material.node_tree):
                    self._watched.setdefault(image.as_pointer(), f"an edit of the image '{image.name}'")
        if group is not None:
            self._watched.update(dict.fromkeys(groups_inside(group), f"an edit of the node group '{group.name}'"))
        self._handlers = []
        for name, action in _ACTIONS:
            if actions is None or name in actions:
                self._add(name, self._action(action))
        if self._watched:
            self._add("depsgraph_update_post", self._updated)

    def _add(self, name, method):
        # not persistent: a file load calls load_pre, then drops every handler that is not (the
        # bake's operator gets no event after a load to remove them)
        def fn(*args):
            method(*args)
        getattr(bpy.app.handlers, name).append(fn)
        self._handlers.append((name, fn))

    def _action(self, action):
        def handler(*args):
            self._stopped(action, now=True)
        return handler

    def _updated(self, scene, depsgraph=None):
        if depsgraph is None or self.reason is not None or self._stop is None:
            return
        found = []
        for update in depsgraph.updates:
            original = getattr(update.id, "original", None) or update.id
            what = self._watched.get(original.as_pointer())
            if what is not None and isinstance(original, (bpy.types.NodeTree, bpy.types.Material, bpy.types.Image)):
                found.append((not isinstance(original, bpy.types.Image), what))
        if found:
            # (the bake's own evaluation runs inside its steps: it is stopped at the next event;
            # an image's edit updates the materials that read it too: the image is named)
            self._stopped(min(found)[1], now=False)

    def _stopped(self, reason, now):
        # an action on the file names the stop (Blender 4.5 may report the group updated by a
        # save or a load just before)
        if self.reason is None or (now and not self._acted):
            self.reason = reason
        self._acted = self._acted or now
        if now and self._stop is not None:
            stop, self._stop = self._stop, None
            stop()

    def remove(self):
        """Stop watching (every handler removed; called again, nothing happens)."""
        for name, fn in self._handlers:
            handlers = getattr(bpy.app.handlers, name)
            if fn in handlers:
                handlers.remove(fn)
        self._handlers = []
