import os

import pytest
from hypothesis import HealthCheck, settings

settings.register_profile("default", deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("ci", deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))


#: modules whose tests take longest (Dask processes, subprocess warm-up checks, the physical loop,
#: campaigns, README and CLI subprocess runs): collected first, so that with several test processes
#: (``-n auto``) none of them is left for the end while the other processes idle
SLOW_FIRST = (
    "test_studies_dask.py",
    "test_warm_up.py",
    "test_physical.py",
    "test_studies_campaign.py",
    "test_readme.py",
    "test_cli_kinematics.py",
)


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(items):
    def rank(item):
        name = item.path.name
        return SLOW_FIRST.index(name) if name in SLOW_FIRST else len(SLOW_FIRST)

    items.sort(key=rank)  # stable: the order inside each group is kept
