"""The names of the scene categories and setups (no heavy imports: the CLI reads them for --help)."""

SETUPS = ("z", "so3", "pile", "tree", "box", "shelf")
"""Table-top setups (the paper's mug setups; ``tree`` needs objects with a handle)."""

CHAIR_SETUPS = ("z", "so3", "pile", "room")
"""Setups for chairs, which stand on a floor (``room``: among walls, tables and a cabinet, seen as a scan)."""

KITCHEN = ("bottle", "bowl", "can", "mug")
"""The categories of ``kitchen`` scenes (the authors' kitchen prior)."""

CATEGORIES = ("mug", "bowl", "bottle", "can", "jar", "chair", "kitchen")
"""Scene categories: one object category each, or ``kitchen`` (bottles, bowls, cans and mugs)."""
