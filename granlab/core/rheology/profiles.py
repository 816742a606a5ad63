"""What a rheology model is fitted on: its :class:`Parameter` declarations, one
experiment's measured profiles (:class:`ExperimentProfiles`) and how the measured slip
is imposed on a predicted speed profile (:class:`SlipAnchor`).

The model interface that uses them is :class:`granlab.core.stages.RheologyModel`.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
from dataclasses import dataclass, field
from typing import Any, Literal, TypeVar

import numpy as np
import pandas as pd

T = TypeVar("T")


@dataclass(frozen=True)
class Parameter:
    """A model parameter: name, default, bounds, unit, description."""

    name: str
    default: float
    lower: float
    upper: float
    unit: str = ""
    description: str = ""
    log_scale: bool = False


@dataclass
class ExperimentProfiles:
    """One experiment's measured fields and boundary data, as a model sees them.

    ``velocity`` is the ``velocity_profile`` table, ``stress`` the ``stress_profile``
    (None for tracking-only data), ``measured`` the ``rheology_measured`` table.

    Treat it as read-only once built: models cache what they derive from it
    (:meth:`derived`). For changed profiles make a changed copy
    (``dataclasses.replace(data, measured=...)``), which starts with an empty cache.
    """

    name: str
    velocity: pd.DataFrame
    measured: pd.DataFrame
    stress: pd.DataFrame | None
    inner_radius_m: float
    outer_radius_m: float
    diameter_m: float
    areal_density_kg_m2: float
    v_slip_m_s: float
    inner_wall_speed_m_s: float
    extra: dict[str, Any] = field(default_factory=dict)
    _derived: dict[Hashable, Any] = field(default_factory=dict, init=False, repr=False,
                                          compare=False)

    def derived(self, key: Hashable, compute: Callable[[], T]) -> T:
        """``compute()``, computed once per ``key`` and kept on this object.

        For what a model derives from the profiles alone, not from its parameters
        (interpolants, bins, the slip anchor): a fit evaluates the model thousands of
        times on the same profiles. ``key`` must name everything else the result depends
        on (e.g. the model's options, a frozen and hashable object); with a key that cannot
        be hashed (options holding a list, say) nothing is kept and ``compute`` runs on
        every call.
        """
        try:
            return self._derived[key]
        except KeyError:
            value = self._derived[key] = compute()
            return value
        except TypeError:  # an unhashable key
            return compute()


@dataclass(frozen=True)
class SlipAnchor:
    """How a model imposes the measured outer-wall slip ``v_m_s`` (m/s) on its speed.

    ``kind`` ``"slip_bins"``: the mean predicted speed over the bin radii ``radii_m``
    ((k,) array, m) equals ``v_m_s`` — the definition of v_slip in the kinematics (mean
    of the outermost bins). ``kind`` ``"outer_wall"``: v(``radii_m``) = ``v_m_s`` at the
    outer-wall radius (a float, m). Models that anchor alike are compared by AIC on equal
    terms; the fit records each model's anchor so that a different one is visible.
    """

    kind: Literal["slip_bins", "outer_wall"]
    radii_m: float | np.ndarray
    v_m_s: float

    def describe(self) -> dict[str, Any]:
        """JSON-able summary: kind, number of anchor radii, speed."""
        n = int(np.size(self.radii_m))
        return {"kind": self.kind, "n_radii": n, "v_slip_m_s": float(self.v_m_s)}

    @classmethod
    def outer_bins(cls, data: ExperimentProfiles, n_bins: int = 3) -> SlipAnchor:
        """The kinematics' definition: mean speed of the ``n_bins`` outermost measured bins
        equals ``data.v_slip_m_s``."""
        r = data.measured["r"].to_numpy(float)
        return cls("slip_bins", r[-n_bins:].copy(), float(data.v_slip_m_s))
