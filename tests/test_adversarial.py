"""The adversarial sweep (tests/adversarial_sweep.py): every case clean."""

from tests.adversarial_sweep import OUTCOMES, sweep


def test_the_adversarial_sweep_has_no_traceback_silence_unnamed_error_wrong_refusal_or_loss():
    outcomes = sweep(log=lambda line: None)
    assert sum(len(v) for v in outcomes.values()) >= 150
    found = {k: outcomes[k] for k in OUTCOMES if k != "clean" and outcomes[k]}
    assert not found, found
