"""The modules that define gin configurables, imported before gin parses a file.

gin knows a configurable only once the module that defines it has run, and `configs.load_config`
rejects a binding of an unknown one (so a misspelled name is an error), so it calls
`register_all()` before parsing. `Config` is registered by `internal.configs` itself; the model
and render settings live in the modules below, which `configs` does not import at module level
(they pull in JAX and Flax, and belong to higher layers).
"""
import importlib

# Every module besides internal.configs with @gin.configurable classes or gin.external_configurable
# calls (tests/gin_setup_test.py checks the list against the source).
CONFIGURABLE_MODULES = ('internal.models', 'internal.nerf_model', 'internal.render_config')


def register_all():
  """Imports each module of CONFIGURABLE_MODULES, registering its configurables (idempotent)."""
  for name in CONFIGURABLE_MODULES:
    importlib.import_module(name)
