"""Every test starts from an empty gin configuration, so bindings a test parsed (through
configs.load_config) cannot leak into the defaults another test's Config() reads."""
import gin
import pytest


@pytest.fixture(autouse=True)
def _clear_gin_config():
  gin.clear_config()
  yield
  gin.clear_config()
