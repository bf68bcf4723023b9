"""The controllers as a network service: ``rimless serve`` and its clients.

The paper's simulator-controller link (Unity <-> MATLAB, Fig. 12) for any external simulator or
robot: newline-delimited JSON over TCP (:mod:`rimless.server.protocol`, ``docs/protocol.md``),
an asyncio server (:mod:`rimless.server.server`) and Python clients
(:mod:`rimless.server.client`).
"""

from rimless.server.client import ControllerClient, RemoteController, RemoteError
from rimless.server.protocol import ERROR_CODES, PROTOCOL_VERSION

__all__ = ["ERROR_CODES", "PROTOCOL_VERSION", "ControllerClient", "RemoteController",
           "RemoteError"]
