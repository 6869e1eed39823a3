"""The live 3D scene: viser on 127.0.0.1 drawing the robot from the core's SI State, and its GUI panel.

A thin client of the core, in a process of its own: the view draws ``controller.snapshot()`` (radians,
metres) as it is, and every panel action is a ``server.core.commands`` value handed to
``controller.submit``. Under ``milr serve`` that "controller" is :class:`server.scene.backend.BackendClient`,
which speaks the console's REST API and state stream, so viser never shares the gait loop's interpreter.

- :mod:`server.scene.view`: the scene nodes (measured solid, commanded ghost, cables), created once;
  :mod:`server.scene.bodies` one body's nodes, :mod:`server.scene.poses` the SI poses they are drawn from.
- :mod:`server.scene.meshes`, :mod:`server.scene.cables`: their geometry.
- :mod:`server.scene.world`: the physics twin's world pose, arena and head trail (``--backend sim``).
- :mod:`server.scene.panel`: the shared widgets; :mod:`server.scene.operators`: the per-client ones
  and the lease of each operator (the page and the panel of one browser share one).
- :mod:`server.scene.server`: :class:`SceneServer`, the updater thread.
- :mod:`server.scene.backend`: :class:`BackendClient`, the console's API as the scene sees it from its own
  process; :mod:`server.scene.process`: that process (``milr serve`` starts it).
- :mod:`server.scene.wire`: viser's own port bounded (frame size, Origin, Host, malformed frames).

- :mod:`server.scene.access`: :class:`ProxyGate`, which lets only clients of the console's proxy act.

The FastAPI proxy (``server.api.viser_proxy``) serves viser's client under ``/viser``; on its upstream
handshake it presents the scene's per-start secret in :data:`PROXY_SECRET_HEADER` and each socket's
console session in :data:`SESSION_HEADER`.
"""

from server.scene.access import PROXY_SECRET_HEADER, ProxyGate
from server.scene.operators import SESSION_HEADER
from server.scene.panel import ControlPanel
from server.scene.poses import RobotPose, pose_from_state
from server.scene.server import SceneServer
from server.scene.view import DrawnFrame, RobotView

__all__ = [
    "PROXY_SECRET_HEADER",
    "SESSION_HEADER",
    "ControlPanel",
    "DrawnFrame",
    "ProxyGate",
    "RobotPose",
    "RobotView",
    "SceneServer",
    "pose_from_state",
]
