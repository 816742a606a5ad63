"""A Herschel-Bulkley-like local rheology as a third-party granlab plugin."""

from .model import HerschelBulkley, hb_inertial_number, speed_from_shear_rate

__all__ = ["HerschelBulkley", "hb_inertial_number", "speed_from_shear_rate"]
__version__ = "0.1.0"
