"""The object set: default YCB objects built procedurally, user/YCB meshes, samples and MJCF.

>>> spec = load_object("mustard_bottle")
>>> model = object_mjcf(spec)          # dm_control mjcf RootElement with one body "object"
>>> samples = object_samples(spec)     # surface / interior / model points + k-d tree
"""

from vihope_env.objects.mjcf import object_mjcf
from vihope_env.objects.samples import ObjectSamples, object_samples
from vihope_env.objects.spec import ObjectSpec, load_object
from vihope_env.objects.symmetries import DEFAULT_SYMMETRIES
from vihope_env.objects.ycb_catalog import YCB_CATALOG, CatalogEntry, catalog_entry, default_object_names

__all__ = [
    "ObjectSpec",
    "load_object",
    "object_mjcf",
    "ObjectSamples",
    "object_samples",
    "default_object_names",
    "catalog_entry",
    "CatalogEntry",
    "YCB_CATALOG",
    "DEFAULT_SYMMETRIES",
]
