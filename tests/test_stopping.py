"""Stop requests: the first interrupts, a second one (the sweep's SIGTERM after the user's) cannot cut
the first one's clean-up short; while training they only ask for a stop."""

from __future__ import annotations

import signal

import pytest

from lkbench.stopping import StopAtNextStep, sigterm_interrupts


def test_a_second_sigterm_does_not_cut_short_the_clean_up_of_the_first():
    cleaned_up = False
    with pytest.raises(KeyboardInterrupt), sigterm_interrupts():
        try:
            signal.raise_signal(signal.SIGTERM)
            pytest.fail("the first SIGTERM must interrupt")
        except KeyboardInterrupt:
            signal.raise_signal(signal.SIGTERM)  # the sweep terminating its interrupted worker
            cleaned_up = True  # e.g. status.json marked interrupted
            raise
    assert cleaned_up


def test_each_command_takes_its_first_sigterm_afresh():
    for _ in range(2):
        with pytest.raises(KeyboardInterrupt), sigterm_interrupts():
            signal.raise_signal(signal.SIGTERM)


def test_while_training_stop_requests_only_ask_and_a_later_sigterm_is_ignored():
    with sigterm_interrupts():
        with StopAtNextStep() as stop:
            assert not stop.requested
            signal.raise_signal(signal.SIGTERM)
            signal.raise_signal(signal.SIGTERM)
            assert stop.requested
        signal.raise_signal(signal.SIGTERM)  # after training: the stop is already under way


def test_a_second_ctrl_c_while_training_stops_at_once_and_the_handlers_come_back():
    before = signal.getsignal(signal.SIGINT)  # SIG_IGN in a background job
    with pytest.raises(KeyboardInterrupt), StopAtNextStep() as stop:
        signal.raise_signal(signal.SIGINT)
        assert stop.requested
        signal.raise_signal(signal.SIGINT)
        pytest.fail("the second Ctrl-C must interrupt")
    assert signal.getsignal(signal.SIGINT) is before
