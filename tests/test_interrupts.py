"""A Ctrl-C whose KeyboardInterrupt was swallowed (say in a __del__) still stops the commit of an output."""

import os
import signal

import pytest

pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")  # the swallowed interrupt

from ego3rt import interrupts
from ego3rt.synth import SynthConfig, generate


@pytest.fixture
def handler():
    previous = signal.getsignal(signal.SIGINT)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    interrupts.install()
    yield
    interrupts.reset()
    signal.signal(signal.SIGINT, previous)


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
