import os

import pytest


def pytest_collection_modifyitems(config, items):
    if os.environ.get("FLEXRIG_HARDWARE") == "1":
        return
    skip = pytest.mark.skip(reason="hardware test: set FLEXRIG_HARDWARE=1 with the rig connected "
                                   "(PCI-MIO-16E-4 as Dev1, or the CAN drive on can0)")
    for item in items:
        if "hardware" in item.keywords:
            item.add_marker(skip)
