"""The built-in robots, one package each: importing this package imports every subpackage, and
each registers its robot (:func:`rimless.model.register_robot`).  Adding a robot is adding a
package here (or, outside the repository, a package registering through the entry point group
``rimless.robots``): nothing else names it (``rimless models`` lists what registered)."""

import importlib
import pkgutil

for _mod in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name != "rimless_wheel"):
    importlib.import_module(f"{__name__}.{_mod.name}")
