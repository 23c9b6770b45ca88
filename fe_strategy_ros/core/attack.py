"""Attack-mode state machine (paper section 2 and eq. 3), vectorised over a batch of races.

AM = 0 normal lap, AM = 1 activation lap (driven normally; attack runs from the next lap),
AM = 2 attack lap. Rules: no activation before ``first_lap`` (laps 1-2 at Marrakesh); at most
``max_activations`` activations; each activation gives ``min_laps``..``max_laps`` attack laps, the
first of which follows the activation lap at once.

Safety car (not specified by the paper, our choice): attack mode cannot run under SC, so an SC
lap is always driven with AM = 0 and ends any pending or running attack; the activation stays
counted (the unused attack laps are forfeited). Activating on an SC lap is refused.

The internal ``phase`` encodes the attack state: 0 free, 1 activated on the last lap,
``1 + j`` attack with j laps done (1 <= j < max_laps).
"""

from __future__ import annotations

import numpy as np

from fe_strategy_ros.core.track import AttackMode

PHASE_FREE = 0
PHASE_ACTIVATED = 1


def n_phases(rules: AttackMode) -> int:
    """Number of phase values: free, activated, and 1..max_laps-1 attack laps done."""
    return rules.max_laps + 1


def attack_laps_left(rules: AttackMode, phase: np.ndarray) -> np.ndarray:
    """Attack laps still available in the current activation (0 when none is active)."""
    phase = np.asarray(phase)
    return np.where(phase == PHASE_FREE, 0, rules.max_laps - (phase - 1))


def allowed_am(rules: AttackMode, lap: int, phase: np.ndarray, used: np.ndarray,
               sc_lap: np.ndarray) -> np.ndarray:
    """Boolean [batch, 3]: which AM values are allowed on ``lap`` (1-based)."""
    phase = np.asarray(phase)
    used = np.asarray(used)
    sc_lap = np.broadcast_to(np.asarray(sc_lap, dtype=bool), phase.shape)
    free = phase == PHASE_FREE
    done = np.maximum(phase - 1, 0)  # attack laps done in this activation
    in_attack = phase >= 2
    ok = np.zeros(phase.shape + (3,), dtype=bool)
    ok[..., 0] = free | (in_attack & (done >= rules.min_laps)) | sc_lap
    ok[..., 1] = (free & (lap >= rules.first_lap) & (used < rules.max_activations) & ~sc_lap)
    ok[..., 2] = ~free & ~sc_lap
    return ok


def resolve_am(rules: AttackMode, lap: int, phase: np.ndarray, used: np.ndarray,
               requested: np.ndarray, sc_lap: np.ndarray):
    """Apply the rules to a requested AM.

    Returns ``(am, next_phase, next_used, corrected)``: the AM actually driven, the next state,
    and whether the request was changed to comply.
    """
    phase = np.asarray(phase, dtype=np.int64)
    used = np.asarray(used, dtype=np.int64)
    req = np.asarray(requested, dtype=np.int64)
    sc_lap = np.broadcast_to(np.asarray(sc_lap, dtype=bool), phase.shape)
    ok = allowed_am(rules, lap, phase, used, sc_lap)
    req_ok = np.take_along_axis(ok, np.clip(req, 0, 2)[..., None], axis=-1)[..., 0]
    req_ok &= (req >= 0) & (req <= 2)
    # Fallback when the request breaks a rule: an activated car must attack; a car in its
    # mandatory attack laps keeps attacking; otherwise drive normally.
    forced = np.where(ok[..., 0], 0, 2)
    am = np.where(req_ok, req, forced)
    am = np.where(sc_lap, 0, am)
    next_phase, next_used = transition(rules, phase, used, am, sc_lap)
    return am, next_phase, next_used, am != req


def transition(rules: AttackMode, phase: np.ndarray, used: np.ndarray, am: np.ndarray,
               sc_lap: np.ndarray):
    """Next (phase, activations used) after driving a lap with a rule-compliant ``am``."""
    done_after = np.maximum(phase - 1, 0) + 1  # attack laps done after this attack lap
    attack_next = np.where(done_after >= rules.max_laps, PHASE_FREE, 1 + done_after)
    next_phase = np.select([am == 1, am == 2], [PHASE_ACTIVATED, attack_next], PHASE_FREE)
    next_phase = np.where(sc_lap, PHASE_FREE, next_phase)
    next_used = used + (am == 1)
    return next_phase.astype(np.int64), next_used.astype(np.int64)
