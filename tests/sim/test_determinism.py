import numpy as np

from workers.sim.policies import random_action


def run(env, variant, seed):
    rng = np.random.default_rng(seed)
    ts = env.reset(variant)
    out = [ts.observation]
    while not ts.last():
        ts = env.step(random_action(env, rng))
        out.append(ts.observation)
    return out


def test_same_seed_and_variant_same_episode(make_small_env):
    a = make_small_env("dry_cloth", horizon=2)
    b = make_small_env("dry_cloth", horizon=2)
    v = a.sampler(4)
    first = run(a, v, 11)
    again = run(a, v, 11)  # the same env, after another episode
    other = run(b, v, 11)  # a fresh env
    for x, y, z in zip(first, again, other):
        for key in x:
            assert np.array_equal(x[key], y[key]) and np.array_equal(x[key], z[key]), key
    assert not np.array_equal(first[-1]["particles"], run(a, a.sampler(5), 11)[-1]["particles"])
