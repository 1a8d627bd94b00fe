"""The simulated world comes from the kb's [world] table, is pinned here, and errors name the key."""

import dataclasses
from types import MappingProxyType

import pytest

from layers.kb import KbError
from sim.node import load_scenario
from sim.worlds import default_world, names, world_for

# The frozen world of kb/waiter/world.toml. Changing a number here changes the world every
# controller is scored in: do it only on purpose, before a comparison, never to reach a target.
PEOPLE = dict(arrival_rate_per_s=0.05, leave_rate_per_s=1 / 120, change_rate_per_s=0.005, p_wants_cup=0.6,
              p_where_a=0.5, p_answer=0.95, p_say_consistent=0.9, p_point=0.7, p_point_consistent=0.9,
              p_wave_on_arrival=0.6, p_leave_per_utterance=0.03, p_leave_per_repeat=0.1, reply_delay_s=0.6,
              utterance_s=0.8, gesture_s=2.0, silence_s=3.0)
WORLDS = {  # name: (speech (bias, weights, sigma, q_min, q_max), activity (...), noise (mu, theta, sigma), occlusion)
    "quiet": ((3.5, (-0.9, -4.0), 0.8, 0.2, 0.98), (2.5, (-1.5, -3.0), 0.8, 0.25, 0.97),
              (0.1, 1 / 30, 0.08), (0.1, 0.05, 0.06)),
    "cafeteria": ((3.5, (-0.9, -4.0), 0.8, 0.2, 0.98), (2.5, (-1.5, -3.0), 0.8, 0.25, 0.97),
                  (0.3, 1 / 30, 0.08), (0.2, 0.05, 0.06)),
    "loud": ((3.5, (-1.2, -4.0), 0.8, 0.2, 0.98), (2.5, (-1.5, -3.0), 0.8, 0.25, 0.97),
             (0.5, 1 / 30, 0.08), (0.35, 0.05, 0.06)),
}


@pytest.fixture(scope="module")
def waiter():
    return load_scenario("waiter")


def test_the_waiter_world_is_frozen(waiter):
    assert names(waiter) == tuple(WORLDS)
    assert world_for(waiter).name == "cafeteria"
    for name, (speech, activity, noise, occlusion) in WORLDS.items():
        w = world_for(waiter, name)
        assert dataclasses.asdict(w.behaviour) == pytest.approx(PEOPLE, rel=1e-12)
        for acc, want in ((w.speech, speech), (w.activity, activity)):
            flat = (want[0], *want[1], *want[2:])
            assert (acc.bias, *acc.weights, acc.sigma, acc.q_min, acc.q_max) == pytest.approx(flat, rel=1e-12)
        for proc, want in ((w.noise, noise), (w.occlusion, occlusion)):
            assert (proc.mu, proc.theta, proc.sigma) == pytest.approx(want, rel=1e-12)


def test_the_world_is_not_the_robot_s_model(waiter):
    """Editing the model's idea of the people leaves the simulated people alone."""
    edited = dataclasses.replace(waiter, params=MappingProxyType({**waiter.params, "p_wants_cup": 0.1}))
    assert world_for(edited).behaviour.p_wants_cup == 0.6


def _with_world(waiter, world):
    return dataclasses.replace(waiter, reserved=MappingProxyType({**waiter.reserved, "world": world}))


def test_world_errors_name_the_file_and_key(waiter):
    base = dict(waiter.reserved["world"])
    with pytest.raises(KbError, match=r"world.toml:\d+: \[world.variants\] no world 'lowd'; did you mean 'loud'"):
        world_for(waiter, "lowd")
    bad = {**base, "people": {**base["people"], "p_wants_cup": 1.5}}
    with pytest.raises(KbError, match=r"\[world.people.p_wants_cup\] .*expected a probability in \[0, 1\]"):
        world_for(_with_world(waiter, bad))
    bad = {**base, "people": {**base["people"], "p_want_cup": 0.5}}
    with pytest.raises(KbError, match=r"\[world.people.p_want_cup\] not a behaviour .*did you mean 'p_wants_cup'"):
        world_for(_with_world(waiter, bad))
    bad = {**base, "variants": {"x": {"speech": {"bais": 1.0}}}}
    with pytest.raises(KbError, match=r"\[world.variants.x.speech.bais\] overrides 'bais', .*did you mean 'bias'"):
        world_for(_with_world(waiter, bad), "x")
    bad = {**base, "speech": {**base["speech"], "q_min": 0.99}}
    with pytest.raises(KbError, match=r"\[world\] accuracy: expected 0 <= q_min <= q_max <= 1"):
        world_for(_with_world(waiter, bad))
    bad = {**base, "ambient": {"noise": {"mean": 2.0, "reversion_per_s": 0.1, "sigma": 0.1}}}
    with pytest.raises(KbError, match=r"\[world.ambient.noise\] mean 2 must be in \[0, 1\]"):
        world_for(_with_world(waiter, bad))


def test_a_scenario_without_a_world_gets_the_simulator_s_defaults(waiter):
    bare = dataclasses.replace(waiter, reserved=MappingProxyType({}))
    assert world_for(bare) == default_world()
    with pytest.raises(KbError, match="no \\[world\\] table, so there is no world 'loud'"):
        world_for(bare, "loud")
