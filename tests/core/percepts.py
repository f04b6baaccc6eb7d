"""`command` called with the arrays of a percept, as the tests of core/controller.py were written."""

import numpy as np

from formation_swarm.core.controller import Percept, command


def command_at(model, t, rel_neighbours, rel_proximity, rel_obstacles, rel_circles=None, circle_radii=None,
               circle_velocities=None, v_est=None, hold=None, sensed=None):
    m = model.dim
    none = np.zeros((0, m))
    x = Percept(0, t, model.neighbours if sensed is None else tuple(sensed), np.asarray(rel_neighbours, float),
                rel_proximity, rel_obstacles, none if rel_circles is None else rel_circles,
                np.zeros(0) if circle_radii is None else circle_radii,
                none if circle_velocities is None else circle_velocities, np.zeros((0, 8)))
    return command(model, x, v_est, hold)
