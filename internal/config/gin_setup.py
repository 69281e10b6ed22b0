"""How gin is set up before a file is parsed: every configurable registered, include lookups
without the false alarms, and a missing include as a one-line error.

gin knows a configurable only once the module that defines it has run, and `configs.load_config`
rejects a binding of an unknown one (so a misspelled name is an error), so it calls
`register_all()` before parsing. `Config` is registered by `internal.config.configs` itself; the
model and render settings live in CONFIGURABLE_MODULES, which `configs` does not import at module
level (they pull in JAX and Flax).

gin looks an include such as `include 'dtu.gin'` up in each search path in turn: '' (the working
directory) first, then the project's configs/. For each path it also asks its package-resource
reader, which logs `ERROR:root:Path not found: dtu.gin` when the name is no package path:
unfiltered, every paper config prints such lines although gin finds the files next, in configs/.
`prepare` (called by `configs.load_config`) installs `IncludeLookupFilter`, which drops exactly
those records whose file does exist in a search path, and checks every include of the gin files
first, so an include of a file that exists nowhere is one `MissingIncludeError` line naming the
including file (gin's own message is a multi-line IOError traceback).
"""
import importlib
import logging
import os
import re

# Every module besides internal.config.configs with @gin.configurable classes or
# gin.external_configurable calls (tests/gin_setup_test.py checks the list against the source).
CONFIGURABLE_MODULES = ('internal.core.models', 'internal.core.nerf_model',
                        'internal.config.render_config')

# gin's package-resource reader logs this (module gin/resource_reader.py, on the root logger).
_GIN_MESSAGE = 'Path not found: %s'
_GIN_MODULE = 'resource_reader'
# `include 'NAME'` or `include "NAME"` at the start of a line (gin's include statement).
_INCLUDE = re.compile(r"""^\s*include\s+(['"])(?P<name>[^'"]+)\1""")


class MissingIncludeError(ValueError):
  """A gin file includes a file that is in no search path; one line naming both."""


def find_include(name, search_dirs):
  """The path gin would open for include `name` (absolute, else '' then each of `search_dirs`),
  or None when no such file exists."""
  prefixes = [''] if os.path.isabs(name) else [''] + list(search_dirs)
  for prefix in prefixes:
    path = os.path.join(prefix, name)
    if os.path.isfile(path):
      return path
  return None


class IncludeLookupFilter(logging.Filter):
  """Drops gin's 'Path not found' records of files that exist in a search path (gin finds them
  a moment later); records of files found nowhere pass, so real failures still show."""

  def __init__(self, search_dirs):
    super().__init__()
    self.search_dirs = tuple(search_dirs)

  def filter(self, record):
    if record.module != _GIN_MODULE or record.msg != _GIN_MESSAGE or not record.args:
      return True
    name = str(record.args[0])
    return find_include(name, self.search_dirs) is None


def install_log_filter(search_dirs, logger=None):
  """Adds one IncludeLookupFilter for `search_dirs` to `logger` (default: the root logger, where
  gin logs); returns it. Calling it again with the same directories adds nothing."""
  logger = logger or logging.getLogger()
  for existing in logger.filters:
    if isinstance(existing, IncludeLookupFilter) and existing.search_dirs == tuple(search_dirs):
      return existing
  new = IncludeLookupFilter(search_dirs)
  logger.addFilter(new)
  return new


def includes(path):
  """The include names of one gin file, in order (comments and other statements ignored)."""
  with open(path) as f:
    return [m.group('name') for m in map(_INCLUDE.match, f) if m]


def check_includes(gin_files, search_dirs):
  """Raises MissingIncludeError unless every include of `gin_files` (and of the files they
  include, recursively) exists in a search path. Missing top-level files are the caller's."""
  seen = set()
  pending = [path for path in gin_files if os.path.isfile(path)]
  while pending:
    path = pending.pop()
    key = os.path.abspath(path)
    if key in seen:
      continue
    seen.add(key)
    for name in includes(path):
      found = find_include(name, search_dirs)
      if found is None:
        raise MissingIncludeError(
            f"{path}: include '{name}' is in neither the working directory nor "
            f"{', '.join(search_dirs)}; fix the name or add the file")
      pending.append(found)


def prepare(gin_files, search_dirs):
  """What `configs.load_config` calls before parsing: the log filter, then the include check."""
  install_log_filter(search_dirs)
  check_includes(gin_files, search_dirs)


def register_all():
  """Imports each module of CONFIGURABLE_MODULES, registering its configurables (idempotent)."""
  for name in CONFIGURABLE_MODULES:
    importlib.import_module(name)
