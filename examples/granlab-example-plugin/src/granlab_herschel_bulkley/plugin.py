"""Hook implementations: what the ``granlab`` entry point of this package names."""

from granlab.core.hookspecs import hookimpl

from .model import HerschelBulkley


@hookimpl
def register_rheology_models(register):
    register(HerschelBulkley)
