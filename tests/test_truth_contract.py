"""The shared device contract on the ``truth`` device, in-process on a virtual scene."""

from __future__ import annotations

from typing import Any, ClassVar

import pytest

from devices.errors import DeviceError
from devices.registry import get_plugin
from devices.sim.scene import Scene
from tests.device_contract import DeviceContract


class TestTruthContract(DeviceContract):
    PLUGIN = "truth"
    URL = "sim://truth"
    SETTINGS: ClassVar[dict[str, Any]] = {"hand_rate_hz": 100, "contact_rate_hz": 30}
    RATE_TOLERANCE = 0.3  # the scene's dense contact geometry shares two cores

    def device_kwargs(self) -> dict[str, Any]:
        return {"sim": Scene(seed=1)}

    def test_close_after_failed_open_is_safe(self) -> None:
        """No port to get wrong: what can fail is a rig without a virtual scene."""
        dev = get_plugin(self.PLUGIN)("dut", self.URL, dict(self.SETTINGS))
        with pytest.raises(DeviceError, match="dut.*virtual scene"):
            dev.open()
        dev.close()
        dev.close()
        assert dev.state == "closed"
