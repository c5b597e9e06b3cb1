"""The Dec-MCTS intent (comms.messages.Intent): its wire form and what decode refuses."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from codec_cases import KEY, MESSAGES, RUN, _same

from comms.codec import MessageError, decode, encode
from comms.messages import Intent, Plan


@pytest.mark.parametrize("name", ["intent", "intent_one"])
def test_intent_round_trips(name):
    msg = MESSAGES[name]
    env = decode(encode(msg, KEY, RUN, 1, 5, 2.0), KEY, RUN)
    assert type(env.msg) is Intent and isinstance(env.msg, Plan)
    _same(env.msg, msg)


def _with(**changes) -> Intent:
    return dataclasses.replace(MESSAGES["intent"], **changes)


@pytest.mark.parametrize("changes, reason", [
    ({"probs": np.array([0.5, 0.3])}, "alternatives: 2 sequences"),
    ({"probs": np.array([0.5, 0.3, 0.1])}, "probs: sum to"),
    ({"probs": np.array([1.2, -0.1, -0.1])}, "probs: must be a non-empty array of probabilities"),
    ({"probs": np.zeros(0)}, "probs: must be a non-empty"),
    ({"alt_poses": np.zeros((1, 4, 3))}, "alternatives: 2 sequences, 1 poses"),
    ({"alternatives": np.zeros((2, 5))}, "alts: shape [2, 5] is not [None, 4]"),
    ({"alt_corners": np.zeros((2, 4, 3, 2))}, "alt_corners: shape"),
    ({"probs": np.array([0.5, np.nan, 0.5])}, "probs: holds non-finite values"),
])
def test_malformed_intents_are_rejected_with_the_reason(changes, reason):
    data = encode(_with(**changes), KEY, RUN, 1, 5, 2.0)
    with pytest.raises(MessageError, match=reason.replace("[", r"\[").replace("]", r"\]")):
        decode(data, KEY, RUN)


def test_sequences_are_aligned_like_the_plan():
    msg = MESSAGES["intent"]
    seqs = msg.sequences(msg.step + 1, 4)
    assert len(seqs) == 3 and [p for _, _, p in seqs] == pytest.approx(list(msg.probs))
    poses, corners = msg.aligned(msg.step + 1, 4)
    np.testing.assert_array_equal(seqs[0][0], poses)
    np.testing.assert_array_equal(seqs[0][1], corners)
    np.testing.assert_array_equal(seqs[2][0], msg.alt_poses[1][[1, 2, 3, 3]])
    assert msg.sequences(msg.step + 4, 4) == [] and msg.sequences(msg.step - 1, 4) == []
