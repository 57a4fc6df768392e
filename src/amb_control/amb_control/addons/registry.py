"""The add-on registry: the kinds of add-on, found through Python entry points.

Each installed distribution may declare add-on plug-ins in the entry-point group
``amb_control.addons`` (``kind = package.module:PLUGIN`` in its setup.py ``entry_points``), as a
pluginlib manifest declares a package's controllers: amb_control declares its own four
(repetitive, peak, phase_comp, afc), and a new kind is one module and one such line, in this package or
any other. The add-on node's ``mode`` choices, ``design <kind>``, the add-on file's model kinds and
the scenario validator all ask this module.

The kind names come from the entry points alone (no plug-in module is imported); ``addon_plugin``
imports the one asked for. The scan follows ``sys.path``: a distribution put on it later (a test's
``.dist-info`` directory) is found by the next call.
"""

from __future__ import annotations

import sys
from functools import lru_cache
from typing import TYPE_CHECKING

from amb_control.addons.plugin import AddonPlugin
from amb_control.errors import AddonPluginError

if TYPE_CHECKING:  # imported where the entry points are read: the nodes that only need OFF need none
    from importlib.metadata import EntryPoint

ENTRY_POINT_GROUP = "amb_control.addons"
#: The add-on node's mode without an add-on; not a kind, never registered.
OFF = "off"


def _order(ep: EntryPoint) -> tuple[bool, str]:
    """amb_control's own kinds first, then the others; by name within each (setuptools writes a
    group's lines sorted, and the order of distributions follows sys.path, so neither is kept)."""
    dist = getattr(ep.dist, "name", "") or ""
    return dist.replace("-", "_").lower() != "amb_control", ep.name


@lru_cache(maxsize=8)
def _entry_points(path: tuple[str, ...]) -> dict[str, EntryPoint]:
    """The group's entry points by kind on ``path`` (the cache key: sys.path as it was), in the
    order of ``_order``."""
    from importlib.metadata import entry_points

    found: dict[str, EntryPoint] = {}
    for ep in sorted(entry_points(group=ENTRY_POINT_GROUP), key=_order):
        seen = found.get(ep.name)
        if seen is None:
            if ep.name == OFF:
                raise AddonPluginError(f"entry point {ep.name} = {ep.value} ({ENTRY_POINT_GROUP}): "
                                       f"{OFF!r} is the add-on node's mode without an add-on, not a kind")
            found[ep.name] = ep
        elif seen.value != ep.value:  # the same distribution twice on the path is no conflict
            raise AddonPluginError(f"add-on kind {ep.name!r} is registered twice in {ENTRY_POINT_GROUP}: "
                                   f"{seen.value} and {ep.value}")
    return found


def _registered() -> dict[str, EntryPoint]:
    return _entry_points(tuple(sys.path))


def addon_kinds() -> tuple[str, ...]:
    """The registered kinds: amb_control's own first, then the others, by name within each."""
    return tuple(_registered())


@lru_cache(maxsize=None)
def _load(name: str, value: str) -> AddonPlugin:
    from importlib.metadata import EntryPoint

    ep = EntryPoint(name, value, ENTRY_POINT_GROUP)
    try:
        plugin = ep.load()
    except Exception as err:  # noqa: BLE001 - whatever the module raises, say which entry point
        raise AddonPluginError(f"add-on kind {name!r}: entry point {value} cannot be loaded "
                               f"({type(err).__name__}: {err})") from err
    if not isinstance(plugin, AddonPlugin):
        raise AddonPluginError(f"add-on kind {name!r}: entry point {value} is a {type(plugin).__name__}, "
                               "not an amb_control.addons.plugin.AddonPlugin instance")
    if plugin.kind != name:
        raise AddonPluginError(f"add-on kind {name!r}: entry point {value} is the plug-in of "
                               f"{plugin.kind!r}; the entry point's name must be its kind")
    return plugin


def addon_plugin(kind: str) -> AddonPlugin:
    """The plug-in of ``kind``; ``AddonPluginError`` naming the registered kinds if there is none."""
    ep = _registered().get(kind)
    if ep is None:
        raise AddonPluginError(f"add-on kind {kind!r} is not registered; registered "
                               f"({ENTRY_POINT_GROUP} entry points): {', '.join(addon_kinds()) or 'none'}")
    return _load(ep.name, ep.value)


def addon_plugins() -> tuple[AddonPlugin, ...]:
    """Every registered plug-in, loaded, in the order of ``addon_kinds``."""
    return tuple(addon_plugin(kind) for kind in addon_kinds())
