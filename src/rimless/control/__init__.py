"""Controllers: a protocol any controller implements, and a registry of the built-in ones.

Importing this package registers every built-in controller (``none``, ``ozc``, ``nmpc``,
``nmpc-ipopt``, ``nmpc-hybrid``, ``nmpc-track``), each with its declaration
(:class:`ControllerInfo`: the sections it reads, the paths it supports), so the registry does
not depend on what else happens to be imported (a Dask worker sees the same controllers).
"""

# The built-in controllers, registered by importing their modules.
from rimless.control import ipopt_nmpc, nmpc, nmpc_hybrid, nmpc_track, ozc, passive  # noqa: F401
from rimless.control.base import (
    CONTROLLER_SECTIONS,
    CONTROLLERS,
    PATHS,
    ControlAction,
    Controller,
    ControllerInfo,
    RecordingController,
    Sample,
    available_controllers,
    controller_info,
    make_controller,
    register_controller,
    require_path,
)

__all__ = ["CONTROLLERS", "CONTROLLER_SECTIONS", "PATHS", "ControlAction", "Controller",
           "ControllerInfo", "RecordingController", "Sample", "available_controllers",
           "controller_info", "make_controller", "register_controller", "require_path"]
