"""LunarLander's continuous step in Python floats: gymnasium's arithmetic, without numpy's scalar calls.

gymnasium's `LunarLander.step` clips the action with `np.clip` three times and takes `np.abs`,
`np.sign` and `np.sqrt` of single numbers; at two actions per step these calls cost about a third
of the step's Python, more than the Box2D world step they surround. `continuous_step` is the same
step (gymnasium 1.4, `render_mode=None`, no wind) on Python floats: the same impulses in the same
order on the same Box2D world, the same random draws, the same observation, reward and
termination, bit for bit (tests/test_envs.py against gymnasium's own step; `LanderVector` falls
back to it for anything else: wind, a render mode, the discrete lander).
"""

from __future__ import annotations

import math

import gymnasium
import numpy as np
from gymnasium.envs.box2d import lunar_lander as ll

COPIED_FROM = "1.4"
"""the gymnasium release whose LunarLander.step this copies; under any other, gymnasium's own step runs"""

_MAIN_Y = ll.MAIN_ENGINE_Y_LOCATION / ll.SCALE
_HALF_W = ll.VIEWPORT_W / ll.SCALE / 2
_HALF_H = ll.VIEWPORT_H / ll.SCALE / 2
_PAD_OFFSET = ll.LEG_DOWN / ll.SCALE


def fast_step_applies(env) -> bool:
    """Whether `continuous_step` is this environment's step: the bare continuous LunarLander of
    the gymnasium release it was copied from, not rendering, without wind."""
    return (gymnasium.__version__.startswith(COPIED_FROM + ".") and type(env) is ll.LunarLander
            and env.continuous and not env.enable_wind and env.render_mode is None)


def _clip(x: float, low: float, high: float) -> float:
    # np.clip's result for a float, NaN included (it passes through both comparisons)
    return low if x < low else high if x > high else x


def continuous_step(env: ll.LunarLander, action) -> tuple[np.ndarray, float, bool]:
    """env.step(action) for an env where `fast_step_applies`: (observation, reward, terminated)."""
    lander = env.lander
    # np.clip(action, -1, +1).astype(np.float64): float32 -> float64 is exact, so clip after it
    main, lateral = _clip(float(action[0]), -1.0, 1.0), _clip(float(action[1]), -1.0, 1.0)
    angle = lander.angle
    tip_x, tip_y = math.sin(angle), math.cos(angle)
    side_x, side_y = -tip_y, tip_x
    u0, u1 = env.np_random.uniform(-1.0, 1.0, 2).tolist()  # the two scalar draws, in one call
    dispersion0, dispersion1 = u0 / ll.SCALE, u1 / ll.SCALE

    m_power = 0.0
    if main > 0.0:
        m_power = (_clip(main, 0.0, 1.0) + 1.0) * 0.5
        ox = tip_x * (_MAIN_Y + 2 * dispersion0) + side_x * dispersion1
        oy = -tip_y * (_MAIN_Y + 2 * dispersion0) - side_y * dispersion1
        position = lander.position
        impulse_pos = (position[0] + ox, position[1] + oy)
        lander.ApplyLinearImpulse((-ox * ll.MAIN_ENGINE_POWER * m_power, -oy * ll.MAIN_ENGINE_POWER * m_power),
                                  impulse_pos, True)

    s_power = 0.0
    if abs(lateral) > 0.5:
        direction = 1.0 if lateral > 0 else -1.0  # np.sign: |lateral| > 0.5, so never 0
        s_power = _clip(abs(lateral), 0.5, 1.0)
        away = 3 * dispersion1 + direction * ll.SIDE_ENGINE_AWAY / ll.SCALE
        ox = tip_x * dispersion0 + side_x * away
        oy = -tip_y * dispersion0 - side_y * away
        position = lander.position
        # gymnasium's 17 (not SIDE_ENGINE_HEIGHT, 14) for x, kept: the physics is theirs
        impulse_pos = (position[0] + ox - tip_x * 17 / ll.SCALE, position[1] + oy + tip_y * ll.SIDE_ENGINE_HEIGHT / ll.SCALE)
        lander.ApplyLinearImpulse((-ox * ll.SIDE_ENGINE_POWER * s_power, -oy * ll.SIDE_ENGINE_POWER * s_power),
                                  impulse_pos, True)

    env.world.Step(1.0 / ll.FPS, 6 * 30, 2 * 30)

    pos = lander.position
    vel = lander.linearVelocity
    legs = env.legs
    state = [
        (pos.x - _HALF_W) / _HALF_W,
        (pos.y - (env.helipad_y + _PAD_OFFSET)) / _HALF_H,
        vel.x * _HALF_W / ll.FPS,
        vel.y * _HALF_H / ll.FPS,
        lander.angle,
        20.0 * lander.angularVelocity / ll.FPS,
        1.0 if legs[0].ground_contact else 0.0,
        1.0 if legs[1].ground_contact else 0.0,
    ]
    shaping = (
        -100 * math.sqrt(state[0] * state[0] + state[1] * state[1])
        - 100 * math.sqrt(state[2] * state[2] + state[3] * state[3])
        - 100 * abs(state[4])
        + 10 * state[6]
        + 10 * state[7]
    )
    reward = 0.0 if env.prev_shaping is None else shaping - env.prev_shaping
    env.prev_shaping = shaping
    reward -= m_power * 0.30
    reward -= s_power * 0.03

    terminated = False
    if env.game_over or abs(state[0]) >= 1.0:
        terminated, reward = True, -100.0
    if not lander.awake:
        terminated, reward = True, 100.0
    return np.array(state, dtype=np.float32), reward, terminated
