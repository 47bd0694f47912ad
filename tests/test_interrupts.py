"""A Ctrl-C whose KeyboardInterrupt was swallowed (say in a __del__) still stops the commit of an output;
a SIGTERM takes the same path."""

import os
import signal

import pytest

pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")  # the swallowed interrupt

from ego3rt import interrupts
from ego3rt.synth import SynthConfig, generate


@pytest.fixture
def handler():
    previous = {signum: signal.getsignal(signum) for signum in (signal.SIGINT, signal.SIGTERM)}
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    interrupts.install()
    yield
    interrupts.reset()
    for signum, action in previous.items():
        signal.signal(signum, action)


class _SwallowsInDel:
    def __del__(self) -> None:
        os.kill(os.getpid(), signal.SIGINT)  # the KeyboardInterrupt raised here is "ignored" by Python


def _swallow_an_interrupt() -> None:
    obj = _SwallowsInDel()
    del obj


def test_a_swallowed_interrupt_is_remembered(handler) -> None:
    assert not interrupts.interrupted()
    _swallow_an_interrupt()  # Python prints "Exception ignored in ..." and goes on
    assert interrupts.interrupted()
    with pytest.raises(KeyboardInterrupt):
        interrupts.raise_if_interrupted()
    interrupts.install()  # the next command starts afresh
    interrupts.raise_if_interrupted()


def test_a_remembered_interrupt_stops_synth_before_the_rename(handler, tmp_path) -> None:
    _swallow_an_interrupt()
    with pytest.raises(KeyboardInterrupt):
        generate(tmp_path / "w", SynthConfig(scenes=2, samples_per_scene=1, image_size=(32, 18)))
    assert list(tmp_path.iterdir()) == []


def test_sigterm_raises_keyboard_interrupt_and_exits_143(handler) -> None:
    """Without the handler SIGTERM would end this very process (the test runner) on the spot."""
    with pytest.raises(KeyboardInterrupt):
        os.kill(os.getpid(), signal.SIGTERM)  # a signal to itself is handled before os.kill returns to Python code
    assert interrupts.interrupted()
    assert interrupts.exit_status() == ("terminated (SIGTERM)", 143)
    with pytest.raises(KeyboardInterrupt):
        os.kill(os.getpid(), signal.SIGINT)  # a second signal does not change what the first one said
    assert interrupts.exit_status() == ("terminated (SIGTERM)", 143)
    interrupts.install()
    with pytest.raises(KeyboardInterrupt):
        os.kill(os.getpid(), signal.SIGINT)
    assert interrupts.exit_status() == ("interrupted", 130)


def test_a_signal_someone_else_handles_is_left_alone() -> None:
    mine = lambda signum, frame: None  # noqa: E731
    previous = signal.signal(signal.SIGTERM, mine)
    try:
        interrupts.install()
        assert signal.getsignal(signal.SIGTERM) is mine
    finally:
        signal.signal(signal.SIGTERM, previous)
        interrupts.reset()
