"""Published dimensions and masses of the default YCB objects.

Numbers are those of the YCB object set's published table (Calli et al., 2015): overall dimensions in
millimetres and mass in grams, converted here to metres and kilograms. ``extents`` is the object's
axis-aligned bounding box in its object frame (x, y, z) as the procedural model builds it; where the
published table gives fewer than three numbers (cans, banana, mug) the missing extent is stated in
``note``.

Object-frame axes (all objects: origin at the volume centroid, see ``procedural.py``):

- upright objects (bottle, cans, boxes, mug, brick): z up; x is the normal of the front (label) face;
- long flat objects (banana, wrench, scissors): x along the length, y across, z the thickness.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["CatalogEntry", "YCB_CATALOG", "default_object_names", "catalog_entry", "ycb_folder_name"]


@dataclass(frozen=True)
class CatalogEntry:
    """One YCB object: id, published size and mass.

    Attributes:
        ycb_id: the three-digit YCB id, e.g. ``"006"``.
        name: short name, e.g. ``"mustard_bottle"``.
        extents: ``(3,)`` bounding-box size (m) along the object-frame x, y, z axes.
        mass: published mass (kg).
        note: how ``extents`` relates to the published numbers.
    """

    ycb_id: str
    name: str
    extents: tuple[float, float, float]
    mass: float
    note: str = ""

    @property
    def folder_name(self) -> str:
        """The YCB folder name, e.g. ``"006_mustard_bottle"``."""
        return f"{self.ycb_id}_{self.name}"


_ENTRIES = (
    CatalogEntry("006", "mustard_bottle", (0.050, 0.085, 0.175), 0.603,
                 "published 50 x 85 x 175 mm: depth (x, front normal) x width (y) x height (z)"),
    CatalogEntry("009", "gelatin_box", (0.028, 0.085, 0.073), 0.097,
                 "published 28 x 85 x 73 mm: thickness x width x height"),
    CatalogEntry("042", "adjustable_wrench", (0.205, 0.055, 0.005), 0.252,
                 "published 205 x 55 x 5 mm: length x head width x thickness"),
    CatalogEntry("037", "scissors", (0.200, 0.087, 0.014), 0.082,
                 "published 200 x 87 x 14 mm: length x width (loops) x thickness"),
    CatalogEntry("005", "tomato_soup_can", (0.066, 0.066, 0.101), 0.349,
                 "published 66 x 101 mm: diameter x height"),
    CatalogEntry("010", "potted_meat_can", (0.050, 0.097, 0.082), 0.370,
                 "published 50 x 97 x 82 mm: depth x width x height (rounded rectangle)"),
    CatalogEntry("007", "tuna_fish_can", (0.085, 0.085, 0.033), 0.171,
                 "published 85 x 33 mm: diameter x height"),
    CatalogEntry("008", "pudding_box", (0.035, 0.110, 0.089), 0.187,
                 "published 35 x 110 x 89 mm: thickness x width x height"),
    CatalogEntry("011", "banana", (0.190, 0.070, 0.036), 0.066,
                 "published 36 x 190 mm: thickness and length; the 70 mm bow height (y) is modelled"),
    CatalogEntry("061", "foam_brick", (0.050, 0.075, 0.050), 0.028,
                 "published 50 x 75 x 50 mm"),
    CatalogEntry("025", "mug", (0.080, 0.117, 0.082), 0.118,
                 "published 80 x 82 mm: body diameter x height; y adds the 37 mm handle"),
)

YCB_CATALOG: dict[str, CatalogEntry] = {e.name: e for e in _ENTRIES}


def default_object_names() -> tuple[str, ...]:
    """Short names of the default objects, in a fixed order: the object id is the index here."""
    return tuple(e.name for e in _ENTRIES)


def catalog_entry(name: str) -> CatalogEntry:
    """Catalog entry for a short name (``"mustard_bottle"``) or YCB folder name (``"006_mustard_bottle"``).

    Raises:
        ValueError: unknown name, listing the available names.
    """
    short = _short_name(name)
    if short not in YCB_CATALOG:
        raise ValueError(
            f"unknown object {name!r}; expected one of {', '.join(default_object_names())} "
            f"(or the YCB folder form, e.g. '006_mustard_bottle'), or pass mesh_path= for your own mesh")
    return YCB_CATALOG[short]


def ycb_folder_name(name: str) -> str:
    """YCB folder name (``"006_mustard_bottle"``) of a default object given either name form."""
    return catalog_entry(name).folder_name


def _short_name(name: str) -> str:
    """Strip a leading ``"NNN_"`` YCB id from a name."""
    head, _, tail = name.partition("_")
    if len(head) == 3 and head.isdigit() and tail:
        return tail
    return name
