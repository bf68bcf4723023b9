"""The native fast path: whole 2D walks in one call of generated C, and the export of
the controller's update as dependency-free C.

``simulate_native(config)`` gives the Trajectory :func:`rimless.sim.simulate` gives (to rounding)
for the built-in models and the controllers "none", "ozc" and "nmpc" (C/GMRES);
``native_supported(config)`` says whether it applies.  Set ``RIMLESS_NATIVE=0`` to keep the
sweep engine on the Python simulator.
"""

from rimless.native.walk import (
    NativeProgram,
    NativeUnsupportedError,
    native_enabled,
    native_supported,
    program,
    simulate_native,
    unsupported_reason,
)

__all__ = ["NativeProgram", "NativeUnsupportedError", "native_enabled", "native_supported",
           "program", "simulate_native", "unsupported_reason"]
