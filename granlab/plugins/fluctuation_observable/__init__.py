"""Built-in fluctuation observables (family ``fluctuation_observable``).

``mae`` (the paper's MAE of F/⟨I⟩, the default), ``mae-debiased`` (the same with its
noise floor removed), ``excess-signed`` (one-sided excess above the bulk line, locally
normalised), ``ring-cv`` (per-ring coefficient of variation, wall over bulk) and
``disk-g2-tracks`` (each disk's load followed along its track). A third-party plugin
adds its own with ``register_fluctuation_observables``; docs/stages/slip_predictor.md
describes each.
"""

from __future__ import annotations

from granlab.core.hookspecs import hookimpl

from .profile import MaeDebiasedObservable, MaeObservable, RingCvObservable, SignedExcessObservable
from .tracks import DiskTrackObservable

OBSERVABLES = (MaeObservable, MaeDebiasedObservable, SignedExcessObservable, RingCvObservable,
               DiskTrackObservable)

__all__ = ["OBSERVABLES", "DiskTrackObservable", "MaeDebiasedObservable", "MaeObservable",
           "RingCvObservable", "SignedExcessObservable"]


@hookimpl
def register_fluctuation_observables(register):
    for cls in OBSERVABLES:
        register(cls)
