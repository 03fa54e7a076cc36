"""The fixed-rate loop helper on a fake clock (no sleeping) and the kind registry."""

from __future__ import annotations

import threading

import pytest

from plantnbv.common.errors import ConfigError
from plantnbv.common.rate import Rate, run_at_rate
from plantnbv.common.registry import Registry, RegistryError


class FakeClock:
    """A clock that only moves when waited on or advanced by hand."""

    def __init__(self) -> None:
        self.t = 100.0
        self.waits: list[float] = []

    def __call__(self) -> float:
        return self.t

    def wait(self, delay_s: float) -> bool:
        self.waits.append(delay_s)
        self.t += delay_s
        return False


def test_ticks_follow_an_absolute_schedule_without_drift():
    clock = FakeClock()
    rate = Rate(100.0, clock=clock, wait=clock.wait)
    times = []
    for i in range(50):
        assert rate.sleep()
        times.append(clock.t)
        clock.t += 0.003 if i % 2 else 0.007  # the work takes 3 or 7 ms
    assert times == pytest.approx([100.0 + 0.01 * (k + 1) for k in range(50)], abs=1e-9)
    assert rate.ticks == 50 and rate.resyncs == 0


def test_a_late_tick_is_caught_up_but_a_long_stall_resyncs():
    clock = FakeClock()
    rate = Rate(100.0, clock=clock, wait=clock.wait, max_lag_s=0.1)
    assert rate.sleep() and clock.t == pytest.approx(100.01)
    clock.t += 0.015  # 5 ms late for the next tick: no wait, schedule kept
    n_waits = len(clock.waits)
    assert rate.sleep() and len(clock.waits) == n_waits
    assert rate.next_tick_s == pytest.approx(100.03)
    clock.t += 0.5  # a stall: restart from now instead of 50 catch-up ticks
    assert rate.sleep()
    assert rate.resyncs == 1 and rate.max_late_s == pytest.approx(0.495)
    assert rate.next_tick_s == pytest.approx(clock.t + 0.01)
    assert rate.sleep() and clock.t == pytest.approx(rate.next_tick_s - 0.01)


def test_stop_event_ends_the_loop_and_wakes_the_wait():
    stop = threading.Event()
    clock = FakeClock()

    def wait(delay_s: float) -> bool:
        clock.t += delay_s
        if len(calls) >= 3:
            stop.set()
        return stop.is_set()

    calls: list[float] = []
    rate = run_at_rate(lambda: calls.append(clock.t), 50.0, stop, clock=clock, wait=wait)
    assert calls == pytest.approx([100.0, 100.02, 100.04])
    assert rate.ticks == 2
    assert not Rate(10.0, stop_event=stop).sleep()  # already stopped: returns at once


def test_run_at_rate_reports_errors_and_goes_on():
    stop = threading.Event()
    clock = FakeClock()
    errors: list[Exception] = []
    n = [0]

    def step() -> None:
        n[0] += 1
        if n[0] == 5:
            stop.set()
        if n[0] % 2:
            raise ValueError(f"bad {n[0]}")

    run_at_rate(step, 100.0, stop, on_error=errors.append, clock=clock, wait=clock.wait)
    assert n[0] == 5 and [str(e) for e in errors] == ["bad 1", "bad 3", "bad 5"]
    stop.clear()
    with pytest.raises(ValueError):
        run_at_rate(step, 100.0, stop, clock=clock, wait=clock.wait)


def test_real_clock_default_wait_uses_the_event():
    stop = threading.Event()
    rate = Rate(1000.0, stop_event=stop)
    assert rate.sleep() and rate.sleep()
    stop.set()
    assert not rate.sleep()


@pytest.mark.parametrize("bad", [0, -1, float("nan"), float("inf"), "10"])
def test_bad_rates_are_config_errors(bad):
    with pytest.raises(ConfigError, match="rate_hz"):
        Rate(bad)


def test_registry_creates_by_kind_and_names_the_known_kinds():
    reg: Registry[object] = Registry("widget")

    @reg.register("a")
    class A:
        def __init__(self, size: int = 1) -> None:
            self.size = size

    @reg.register("b")
    class B(A):
        pass

    assert reg.kinds() == ("a", "b") and "a" in reg and "c" not in reg
    assert A.kind == "a" and B.kind == "b"
    w = reg.create("b", size=3)
    assert isinstance(w, B) and w.size == 3
    with pytest.raises(RegistryError, match=r"unknown widget kind 'c'; known: a, b"):
        reg.create("c")
    assert issubclass(RegistryError, ConfigError)
    with pytest.raises(RegistryError, match="already registered"):
        reg.register("a")(type("Other", (), {}))
    reg.register("a")(A)  # the same class again (module re-import) is fine


def test_registry_declared_kinds_import_their_module_on_create(tmp_path, monkeypatch):
    reg: Registry[object] = Registry("gadget")
    mod = tmp_path / "plantnbv_test_gadget_mod.py"
    mod.write_text(
        "import sys\n"
        "REG = sys.modules['plantnbv_test_registry_holder'].REG\n"
        "@REG.register('lazy')\n"
        "class Lazy:\n"
        "    def __init__(self, x=0):\n"
        "        self.x = x\n"
    )
    (tmp_path / "plantnbv_test_silent_mod.py").write_text("")
    holder = type(__import__("sys"))("plantnbv_test_registry_holder")
    holder.REG = reg
    monkeypatch.setitem(__import__("sys").modules, "plantnbv_test_registry_holder", holder)
    monkeypatch.syspath_prepend(str(tmp_path))
    reg.declare("lazy", "plantnbv_test_gadget_mod")
    reg.declare("silent", "plantnbv_test_silent_mod")
    assert reg.kinds() == ("lazy", "silent")
    assert reg.create("lazy", x=2).x == 2
    with pytest.raises(RegistryError, match="did not register"):
        reg.create("silent")


def test_worker_runs_until_stopped_and_restarts():
    from plantnbv.common.rate import Worker

    laps = []
    w = None

    def loop():
        laps.append(0)
        w.stop_event.wait()  # a loop that runs until it is told to stop

    w = Worker(loop, "test-worker")
    w.start()
    w.start()  # already running: no second thread
    assert w.running
    w.stop(timeout_s=10)
    assert not w.running and laps == [0]
    w.start()
    w.stop(timeout_s=10)
    assert laps == [0, 0]
