"""What a gait is, and the registry of gaits: the :class:`Gait` protocol, :class:`GaitParams`, and
:func:`register` / :func:`get` / :func:`names`.

One module per gait declares everything about it: the ``GaitParams`` fields it uses and their ranges
(:class:`ParamRange`), its bend (alpha) and plane (beta) waves, the morphology it runs in, whether the bases
turn while it runs, and the report checks that judge it. The console reads these declarations instead of
branching on gait names, so a new gait is one module that calls :func:`register`.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from kinematics.geometry import DEG

FloatArray = npt.NDArray[np.float64]

GaitName = str
"""A registered gait's name (:func:`names`); the paper's four are :data:`GAITS`."""

GAITS: tuple[str, ...] = ("lateral_undulation", "sidewinding", "rolling", "twisting")
"""The four gaits of the paper (Sec. III-B), registered at import; :func:`names` lists every registered
one."""


@dataclass(frozen=True)
class ParamRange:
    """Closed interval of one ``GaitParams`` field, SI, with the reason for each end."""

    attr: str
    """The ``GaitParams`` attribute."""
    lo: float
    """Smallest accepted value, SI."""
    hi: float
    """Largest accepted value, SI."""
    why_lo: str
    """Reason for the lower bound, quoted when a value is refused."""
    why_hi: str
    """Reason for the upper bound, quoted when a value is refused."""

    def within(self, lo: float, hi: float, *, why_lo: str | None = None,
               why_hi: str | None = None) -> ParamRange:
        """This range narrowed to [lo, hi] (a gait that accepts less than the table), with new reasons."""
        return ParamRange(self.attr, lo, hi, why_lo or self.why_lo, why_hi or self.why_hi)


_BEND_LIMIT = 70.0 * DEG  # the default geometry's joint bend limit (the paper: module self-collision)

PARAM_RANGES: MappingProxyType[str, ParamRange] = MappingProxyType({
    r.attr: r
    for r in (
        ParamRange("A", 0.0, _BEND_LIMIT, "amplitude is a magnitude", "bend limit"),
        ParamRange("xi", 0.0, 2.5, "waves on the body cannot be negative",
                   "N/2 waves on 5 joints is the sampling limit"),
        ParamRange("omega", -5.0, 5.0, "API range", "API range"),
        ParamRange("G", 0.0, 3.0, "G=0 is the rigid (bidirectionally non-compliant) end",
                   "beyond G=3 the slack stops the wave (paper: high G loses progression)"),
        ParamRange("A_h", 0.0, _BEND_LIMIT, "amplitude is a magnitude", "bend limit"),
        ParamRange("A_v", 0.0, _BEND_LIMIT, "amplitude is a magnitude", "bend limit"),
        ParamRange("roll_speed", -60.0 * DEG, 60.0 * DEG, "API range", "API range"),
        ParamRange("offset", -_BEND_LIMIT, _BEND_LIMIT, "bend limit", "bend limit"),
    )
})
"""The widest range of every numeric ``GaitParams`` field, SI: what any gait may accept. A gait declares
the fields it uses with these ranges, or narrower ones (:meth:`ParamRange.within`)."""


@runtime_checkable
class Gait(Protocol):
    """One gait template: a frozen, hashable object registered under its :attr:`name`.

    The wave is a function of the phase phi (the loop integrates phi += 2 pi omega dt) and, for a gait whose
    bases turn, of the integrated roll angle. Arrays are per joint (shape ``phase.shape + (N,)``).
    """

    @property
    def name(self) -> str:
        """Registry key, the ``GaitParams.name`` that selects it."""
        ...

    @property
    def equations(self) -> str:
        """Where the template comes from, e.g. ``"Eq. 4"`` (shown in the docs and the report)."""
        ...

    @property
    def params(self) -> tuple[ParamRange, ...]:
        """The ``GaitParams`` fields the gait uses, each with the range it accepts (SI)."""
        ...

    @property
    def morphology(self) -> str | None:
        """The named morphology (``MORPHOLOGIES``) it runs in; None: it runs from whatever planes the body
        has (a transition is planned to reach the named one before the wave starts)."""
        ...

    @property
    def rolls(self) -> bool:
        """Whether the rolling bases turn while it runs (beta comes from the wave, Eq. 9): the loop then
        integrates ``roll_speed`` into the roll angle, and the planes it stops in become the morphology."""
        ...

    @property
    def wave(self) -> bool:
        """Whether the joints carry a periodic wave at ``omega``: its cycles can be counted (a trial step's
        ``cycles``), settled in, and locomotion measured per cycle."""
        ...

    def angles(
        self, phase: FloatArray, params: GaitParams, *, n_joints: int, beta0: npt.ArrayLike | None,
        roll_angle: FloatArray, flip: bool,
    ) -> tuple[FloatArray, FloatArray]:
        """Bends alpha and absolute planes beta at ``phase`` (shape ``(..., 1)``); ``beta0`` the planes the
        body starts from (or None), ``roll_angle`` (``(..., 1)``) the integrated roll, ``flip`` the flip
        compensation."""
        ...

    def rates(
        self, phase: FloatArray, params: GaitParams, *, n_joints: int, flip: bool
    ) -> tuple[FloatArray, FloatArray]:
        """d alpha/dt and d beta/dt, rad/s, for constant parameters at ``phase`` (shape ``(..., 1)``)."""
        ...

    def amplitudes(self, params: GaitParams, *, n_joints: int) -> FloatArray:
        """Per-joint wave amplitude, shape (N,): the A that Eq. 2's compliance band scales at each joint."""
        ...

    def peak_bends(self, params: GaitParams, *, n_joints: int) -> FloatArray:
        """Largest |alpha_i| the wave reaches per joint, shape (N,): Eq. 2's band is laid over it."""
        ...

    def wave_offsets(self, n_joints: int, *, flip: bool) -> FloatArray | None:
        """The per-joint phase constants c_i of a travelling serpenoid wave A_i sin(2 pi xi i/N - phi + c_i)
        (for reading xi back from measured phases), or None when the gait is no such wave."""
        ...

    def report_checks(self, params: GaitParams) -> tuple[str, ...]:
        """The trial report's check families for a segment at ``params``, in order (names the report
        registry knows: ``wave``, ``beta``, ``bend``, ``roll_speed``, or one a gait registers there)."""
        ...


_REGISTRY: dict[str, Gait] = {}
_LOADERS: dict[str, str] = {}


def register(gait: Gait, *, loader: str | None = None) -> Gait:
    """Add ``gait`` to the registry under ``gait.name``; returns it. Refuses (ValueError) a name already
    taken, a non-identifier name, or a declared field that is not a numeric ``GaitParams`` field or whose
    range leaves :data:`PARAM_RANGES`.

    ``loader`` (``"package.module:function"``) registers the same gait in another process: a gait
    registered at run time rather than imported by this package gives one, so the children that compute
    trial reports (``server.trials.summary``) know it too (:func:`loaders`, :func:`load`)."""
    name = getattr(gait, "name", None)
    if not isinstance(gait, Gait):
        raise TypeError(f"gait must implement the Gait protocol, got {type(gait).__name__}")
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"gait name must be an identifier (letters, digits, _), got {name!r}")
    if name in _REGISTRY:
        raise ValueError(f"gait name {name!r} is already registered (by {type(_REGISTRY[name]).__name__}); "
                         f"unregister it first or choose another name; registered: {', '.join(_REGISTRY)}")
    for r in gait.params:
        table = PARAM_RANGES.get(r.attr)
        if table is None:
            raise ValueError(f"gait {name!r}: params must name fields of {', '.join(PARAM_RANGES)}, "
                             f"got {r.attr!r}")
        if not (table.lo <= r.lo <= r.hi <= table.hi):
            raise ValueError(f"gait {name!r}: the range of {r.attr} must lie within [{table.lo:g}, "
                             f"{table.hi:g}] (SI), got [{r.lo:g}, {r.hi:g}]")
    if loader is not None:
        _check_loader(loader)
    _REGISTRY[name] = gait
    if loader is not None:
        _LOADERS[name] = loader
    return gait


def _check_loader(spec: str) -> tuple[str, str]:
    module, _, func = spec.partition(":") if isinstance(spec, str) else ("", "", "")
    if not (all(p.isidentifier() for p in module.split(".")) and func.isidentifier()):
        raise ValueError(f"loader must be 'package.module:function', got {spec!r}")
    return module, func


def loaders() -> tuple[str, ...]:
    """The loaders of the gaits registered with one (see :func:`register`), in registration order."""
    return tuple(_LOADERS.values())


def load(spec: str) -> None:
    """Run a loader (``"package.module:function"``): import the module and call the function, which
    registers its gait (and whatever else it needs, such as a report check)."""
    module, func = _check_loader(spec)
    getattr(importlib.import_module(module), func)()


def unregister(name: str) -> Gait:
    """Remove a gait from the registry and return it (ValueError naming the known gaits if absent)."""
    gait = get(name)
    if name == GaitParams.name:
        raise ValueError(f"gait {name!r} is the default gait and cannot be unregistered")
    del _REGISTRY[name]
    _LOADERS.pop(name, None)
    return gait


def get(name: str) -> Gait:
    """The registered gait of that name; ValueError naming the known ones otherwise."""
    gait = _REGISTRY.get(name) if isinstance(name, str) else None
    if gait is None:
        raise ValueError(f"gait must be one of {list(_REGISTRY)}, got {name!r}")
    return gait


def find(name: object) -> Gait | None:
    """The registered gait of that name, or None (for readers of old recordings)."""
    return _REGISTRY.get(name) if isinstance(name, str) else None


def names() -> tuple[str, ...]:
    """The registered gait names, in registration order (the paper's four first)."""
    return tuple(_REGISTRY)


def gaits_using(attr: str) -> tuple[str, ...]:
    """The registered gaits that declare ``GaitParams`` field ``attr``, in registration order."""
    return tuple(n for n, g in _REGISTRY.items() if any(r.attr == attr for r in g.params))


def param_range(gait: str, attr: str) -> ParamRange | None:
    """The range gait ``gait`` declares for ``attr`` (None: it does not use the field)."""
    return next((r for r in get(gait).params if r.attr == attr), None)


def standard(*attrs: str) -> tuple[ParamRange, ...]:
    """The table ranges (:data:`PARAM_RANGES`) of some fields, for a gait's ``params`` declaration."""
    return tuple(PARAM_RANGES[a] for a in attrs)


@dataclass(frozen=True)
class GaitParams:
    """One gait: its name and the parameters of the paper's templates (Eqs. 4, 6, 7, 9). Radians, Hz, rad/s.

    The one SI gait value of the whole console: the controller's target, the state's snapshot and the
    commands all carry it. Which fields a gait reads is its own declaration (``Gait.params``).
    """

    name: GaitName = "lateral_undulation"
    """Which template (Sec. III-B): lateral_undulation, sidewinding, rolling, twisting, or another
    registered gait (``kinematics.gaits.names()``)."""
    A: float = 60.0 * DEG
    """Wave amplitude of lateral undulation (Eq. 4) and rolling (Eq. 7), radians."""
    xi: float = 1.1
    """Spatial frequency: waves expressed on the body (Eqs. 4, 6, 7)."""
    omega: float = 0.2
    """Temporal frequency, Hz; its sign sets the direction of the travelling wave (Eqs. 4, 6, 7). The default
    is what a 2XL430 spool can follow at A = 60 deg with the placeholder geometry (see peak_motor_speeds)."""
    G: float | tuple[float, ...] = 0.0
    """Generalized compliance of Eq. 2 (0 = exact lengths, 1 = the paper's lattice setting): one value for
    every joint, or one per joint (Eq. 2's G_i; the paper uses G_i = 1 throughout)."""
    A_h: float = 60.0 * DEG
    """Sidewinding amplitude of the horizontal-plane (odd) joints, radians (Eq. 6; paper trials: 60 deg)."""
    A_v: float = 30.0 * DEG
    """Sidewinding amplitude of the vertical-plane (even) joints, radians (Eq. 6; paper trials: 30 deg)."""
    roll_speed: float = 10.0 * DEG
    """Twisting: speed of each rolling base relative to its predecessor, rad/s (Eq. 9's omega; paper trials
    5.6 to 22.5 deg/s)."""
    offset: float = 0.0
    """Turning offset of lateral undulation, radians: added to every bend angle (alpha_i = Eq. 4 + offset),
    the standard way to steer a serpenoid. Not in the paper's templates; the other gaits ignore it."""
    flip_compensation: bool = False
    """Negate the bend of every joint whose plane is turned by 180 deg relative to the reference plane of its
    kind (``plane_flip_signs``). Off by default, the paper's pattern as written: read as absolute, its
    sidewinding planes {90, 0, -90, 0, 90} flip joint 2's vertical bend, so the vertical joints bend nearly
    in phase (an arch); on, they carry a travelling wave. Affects sidewinding and rolling only."""

    def __post_init__(self) -> None:
        if self.name not in _REGISTRY:
            raise ValueError(f"name must be one of {list(_REGISTRY)}, got {self.name!r}")
        for name in ("A", "xi", "omega", "A_h", "A_v", "roll_speed", "offset"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value)):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
        G = self.G if isinstance(self.G, tuple) else (self.G,)
        if not G or not all(isinstance(g, int | float) and math.isfinite(g) and g >= 0 for g in G):
            raise ValueError(f"G must be a finite number >= 0, or a non-empty tuple of them, got {self.G!r}")
        for name in ("A", "A_h", "A_v"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if not isinstance(self.flip_compensation, bool):
            raise ValueError(f"flip_compensation must be a bool, got {self.flip_compensation!r}")


def registered() -> Mapping[str, Gait]:
    """A read-only view of the registry, name -> gait."""
    return MappingProxyType(_REGISTRY)
