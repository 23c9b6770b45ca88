"""StopFlag: a stop signal while a node is built interrupts it, but never inside importlib.

CI once saw ``Exception ignored in: <function _get_module_lock.<locals>.cb>`` followed by the
KeyboardInterrupt of a SIGTERM: raised inside one of importlib's weakref callbacks, the interrupt
was printed and lost. No ROS here: the handler is called as Python calls it, with the frame.
"""

import signal
import sys
import time

import pytest

from fe_strategy_ros.nodes.lifecycle import StopFlag, in_import_machinery, in_jit_compiler

IMPORTLIB_CODE = compile("def current():\n    return sys._getframe()\n",
                         "<frozen importlib._bootstrap>", "exec")


def frame_in_importlib():
    scope = {"sys": sys}
    exec(IMPORTLIB_CODE, scope)
    return scope["current"]()


@pytest.fixture
def flag():
    saved = {s: signal.getsignal(s) for s in (signal.SIGALRM, signal.SIGTERM)}
    f = StopFlag()
    yield f
    signal.setitimer(signal.ITIMER_REAL, 0)
    for s, h in saved.items():
        signal.signal(s, h)


def test_frames_of_importlib_and_below_are_recognised():
    inner = frame_in_importlib()
    assert in_import_machinery(inner)
    assert not in_import_machinery(sys._getframe())


def test_a_signal_inside_the_jit_compiler_is_deferred_then_raised(flag):
    """CI saw ``Exception ignored on calling ctypes callback function: <function
    ExecutionEngine._raw_object_cache_notify ...>`` and the KeyboardInterrupt of a SIGTERM
    sent while the SDP node compiled its DP step: llvmlite's callback printed it and dropped
    it. There the raise waits until Python is out of numba and llvmlite."""
    code = compile("def current():\n    return sys._getframe()\n",
                   "/venv/site-packages/llvmlite/binding/executionengine.py", "exec")
    scope = {"sys": sys}
    exec(code, scope)
    inner = scope["current"]()
    assert in_jit_compiler(inner) and not in_jit_compiler(sys._getframe())
    flag.interruptible = True
    flag._handler(signal.SIGTERM, inner)  # no raise here
    assert flag.stop and flag.interruptible
    with pytest.raises(KeyboardInterrupt, match="signal 15"):
        time.sleep(1.0)  # the retry (SIGALRM) raises once out of it


def test_signal_while_interruptible_raises_at_once(flag):
    flag.interruptible = True
    with pytest.raises(KeyboardInterrupt):
        flag._handler(signal.SIGTERM, sys._getframe())
    assert flag.stop and not flag.interruptible


def signal_inside_importlib(flag):
    try:
        flag._handler(signal.SIGTERM, frame_in_importlib())
    except KeyboardInterrupt:
        pytest.fail("raised inside importlib, where Python prints and drops it")


def test_signal_inside_importlib_is_deferred_then_raised(flag):
    flag.interruptible = True
    signal_inside_importlib(flag)
    assert flag.stop and flag.interruptible
    with pytest.raises(KeyboardInterrupt, match="signal 15"):
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            time.sleep(0.001)
    assert not flag.interruptible


def test_signal_after_the_build_only_records(flag):
    flag._handler(signal.SIGINT, sys._getframe())
    assert flag.signum == signal.SIGINT and flag.stop


def test_a_deferred_interrupt_is_dropped_once_the_node_is_built(flag):
    flag.interruptible = True
    signal_inside_importlib(flag)
    flag.interruptible = False  # the node came up before the retry
    time.sleep(0.1)  # the retry fires and does nothing
    assert flag.stop
