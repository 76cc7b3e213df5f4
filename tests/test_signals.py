"""Ctrl-C against the collect: a worker-pipe message is read whole or not at all, an episode taken off its env is written."""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import pickle
import signal
import struct
import threading
import time

import pytest

from diam.collection.signals import signals_deferred

SECOND = ("done", 7)  # the message after the interrupted one


def _send_in_two_halves(conn, pause: float, halfway: threading.Event) -> None:
    """Write one Connection message (length header, pickled body) and a second one, pausing in
    the middle of the first body (``halfway`` set): the reader then waits inside ``recv``."""
    body = pickle.dumps(("ep", list(range(50_000))))
    second = pickle.dumps(SECOND)
    fd = conn.fileno()
    frame = struct.pack("!i", len(body)) + body
    half = len(frame) // 2
    os.write(fd, frame[:half])
    halfway.set()
    time.sleep(pause)
    for piece in (frame[half:], struct.pack("!i", len(second)) + second):
        view = memoryview(piece)
        while view:
            view = view[os.write(fd, view):]


def _interrupt_during_recv(deferred: bool):
    reader, writer = mp.Pipe(duplex=False)
    halfway = threading.Event()
    sender = threading.Thread(target=_send_in_two_halves, args=(writer, 0.6, halfway))

    def interrupt() -> None:  # SIGINT to the main thread (where a Ctrl-C lands) mid-message
        halfway.wait(30)
        time.sleep(0.2)
        signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)

    timer = threading.Thread(target=interrupt)
    sender.start()
    timer.start()
    first = None
    try:
        try:
            if deferred:
                with signals_deferred():
                    first = reader.recv()
            else:
                first = reader.recv()
        except KeyboardInterrupt:
            interrupted = True
        else:
            interrupted = False
        return first, interrupted, reader, sender
    finally:
        timer.join()


@pytest.fixture
def default_sigint():
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def test_ctrl_c_inside_recv_takes_effect_after_the_whole_message(default_sigint):
    first, interrupted, reader, sender = _interrupt_during_recv(deferred=True)
    assert interrupted  # the Ctrl-C is not lost...
    assert first is not None and first[0] == "ep" and len(first[1]) == 50_000  # ...and the message is whole
    assert reader.recv() == SECOND  # the pipe is still in step
    sender.join()


def test_ctrl_c_inside_a_plain_recv_desyncs_the_pipe(default_sigint):
    """Why the deferral is there: without it the next recv reads from a message's middle."""
    first, interrupted, reader, sender = _interrupt_during_recv(deferred=False)
    assert interrupted and first is None
    os.set_blocking(reader.fileno(), False)
    left = b""
    while sender.is_alive():  # drain what is left, so that the sender can finish
        with contextlib.suppress(BlockingIOError):
            left += os.read(reader.fileno(), 1 << 16)
        time.sleep(0.01)
    with contextlib.suppress(BlockingIOError):
        while chunk := os.read(reader.fileno(), 1 << 16):
            left += chunk
    second = pickle.dumps(SECOND)
    # Half of the first message is still in the pipe: the next recv would read it as a length.
    assert len(left) > len(second) + 4 and left[:4] != struct.pack("!i", len(second))


def test_deferred_sigterm_reaches_its_handler_after_the_block():
    seen = []
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: seen.append(signum))
    try:
        with signals_deferred():
            signal.raise_signal(signal.SIGTERM)
            assert seen == []
        assert seen == [signal.SIGTERM]
    finally:
        signal.signal(signal.SIGTERM, previous)


class _InterruptedWriter:
    """Keeps episodes in memory; a Ctrl-C arrives while the first one is being written."""

    def __init__(self):
        self.episodes = []

    def append_episode(self, obs, next_obs, actions, rewards, costs, terminated):
        if not self.episodes:
            signal.raise_signal(signal.SIGINT)
        self.episodes.append(len(rewards))


def test_ctrl_c_while_an_episode_is_written_keeps_the_others_of_that_step(default_sigint):
    """Two envs end their 200-step episodes at the same step: a Ctrl-C during the first write
    takes effect after both are handed to the writer (before, the second was dropped)."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from diam.algos import PPOLag
    from diam.collection.recorder import EpisodeRecorder
    from diam.wrappers import make_env

    env = DummyVecEnv([lambda: make_env("BallCircle")] * 2)
    writer = _InterruptedWriter()
    model = PPOLag("MlpPolicy", env, cost_limit=[20.0], n_steps=256, batch_size=64, n_epochs=1, seed=0, device="cpu")
    with pytest.raises(KeyboardInterrupt):
        model.learn(1024, callback=EpisodeRecorder(writer, 1))
    assert writer.episodes == [200, 200]
    env.close()
