"""The add-on plug-ins (ch. 3 and later): the interface (``plugin``), the registry that finds them
through the ``amb_control.addons`` entry points (``registry``), and one module per kind."""

from amb_control.addons.plugin import AddonPlugin, AddonRuntime, DesignOutcome
from amb_control.addons.registry import ENTRY_POINT_GROUP, OFF, addon_kinds, addon_plugin, addon_plugins

__all__ = ["ENTRY_POINT_GROUP", "OFF", "AddonPlugin", "AddonRuntime", "DesignOutcome", "addon_kinds",
           "addon_plugin", "addon_plugins"]
