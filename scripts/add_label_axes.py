"""Add the default objects' label-side axes to dataset folders written before they were stored.

Folders generated since session 36 carry ``label_axis_<i>`` in ``objects.npz`` (the target of
:mod:`vihope.models.label_side`); older ones do not, and ``vihope-chooser fit --label-side`` refuses
them. This rewrites each folder's ``objects.npz`` atomically with the axes of
:func:`vihope_env.objects.load_object` (default objects only; the shards are untouched).

    python scripts/add_label_axes.py data/vihope_extra960 data/vihope_extra1080
"""

from __future__ import annotations

import argparse
from pathlib import Path
from types import SimpleNamespace

from vihope.data.manifest import OBJECTS_NAME, read_objects, write_objects
from vihope_env.objects import default_object_names, load_object


def add_label_axes(root: str | Path) -> int:
    """Rewrite ``<root>/objects.npz`` with the default objects' label axes; returns how many it set."""
    path = Path(root) / OBJECTS_NAME
    names, objs = read_objects(path)
    unknown = sorted(set(names) - set(default_object_names()))
    if unknown:
        raise ValueError(f"{path} holds objects that are not default objects ({unknown}); their label sides "
                         "are not known here")
    samples = [SimpleNamespace(**{**o, "label_axis": load_object(n).label_axis}) for n, o in zip(names, objs)]
    write_objects(path, names, samples)
    return sum(s.label_axis is not None for s in samples)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("roots", nargs="+", help="dataset folders")
    for root in p.parse_args().roots:
        print(f"{root}: {add_label_axes(root)} label axes")


if __name__ == "__main__":
    main()
