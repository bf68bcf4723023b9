"""Controllers: a protocol any controller implements, and a registry of the built-in ones."""

from rimless.control.base import (
    CONTROLLERS,
    ControlAction,
    Controller,
    RecordingController,
    Sample,
    available_controllers,
    make_controller,
    register_controller,
)

__all__ = ["CONTROLLERS", "ControlAction", "Controller", "RecordingController", "Sample",
           "available_controllers", "make_controller", "register_controller"]
