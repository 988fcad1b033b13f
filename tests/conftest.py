"""Suite-wide settings: hypothesis without deadlines (the cores are shared), and a city cache that
lives with the test run instead of the user's home directory."""

import os

import pytest
from hypothesis import settings

settings.register_profile("landsite", deadline=None)
settings.load_profile("landsite")


@pytest.fixture(autouse=True, scope="session")
def _city_cache(tmp_path_factory):
    """Point LANDSITE_CACHE at one directory shared by every xdist worker of this run."""
    if "LANDSITE_CACHE" in os.environ:
        yield
        return
    root = tmp_path_factory.getbasetemp()
    shared = (root.parent if os.environ.get("PYTEST_XDIST_WORKER") else root) / "landsite-cache"
    shared.mkdir(exist_ok=True)
    os.environ["LANDSITE_CACHE"] = str(shared)
    yield
    os.environ.pop("LANDSITE_CACHE", None)


@pytest.fixture(scope="session")
def small_cfg():
    """The configuration of the shared small city (defaults, 200 m city)."""
    from landsite.config import load_config
    from worlds import SMALL

    return load_config(overrides=SMALL)


@pytest.fixture(scope="session")
def small_city(small_cfg):
    """The one shared generated city: seed 5, 200 m, through the run's city cache. Read it, never
    change it: a simulator moves a city's transients in place, so give it ``worlds.fresh(small_city)``."""
    from landsite.world.city import load_city

    return load_city(5, small_cfg)
