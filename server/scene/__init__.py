"""The live 3D scene: viser on 127.0.0.1 drawing the robot from the core's SI State, and its GUI panel.

A thin client of the core: the view draws ``controller.snapshot()`` (radians, metres) as it is, and
every panel action is a ``server.core.commands`` value handed to ``controller.submit``.

- :mod:`server.scene.view`: the scene nodes (measured solid, commanded ghost, cables), created once.
- :mod:`server.scene.meshes`, :mod:`server.scene.cables`: their geometry.
- :mod:`server.scene.panel`: the shared widgets; :mod:`server.scene.operators`: the per-client ones
  and the lease of each operator (the page and the panel of one browser share one).
- :mod:`server.scene.server`: :class:`SceneServer`, the updater thread, :func:`start_scene`.

The FastAPI proxy (``server.api.viser_proxy``) serves viser's client under ``/viser`` and tells the
panel each socket's console session through the :data:`SESSION_HEADER` of its upstream handshake.
"""

from server.scene.operators import SESSION_HEADER
from server.scene.panel import ControlPanel
from server.scene.server import SceneServer, start_scene
from server.scene.view import DrawnFrame, RobotPose, RobotView, pose_from_state

__all__ = [
    "SESSION_HEADER",
    "ControlPanel",
    "DrawnFrame",
    "RobotPose",
    "RobotView",
    "SceneServer",
    "pose_from_state",
    "start_scene",
]
