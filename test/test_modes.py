"""
The enums of the modes and statuses (``core.modes``) against the parameter tables and the step.

Each enum has exactly the choices its parameter lists in ``params.py``; ``StepOutput.status``
is a ``Status`` equal to its string, also in JSON and numpy, for every status a step can give.
"""
from __future__ import annotations

import json
import math

from ipid_controller.core.closed_loop import run_closed_loop
from ipid_controller.core.controller import Controller, ControllerConfig, Measurement
from ipid_controller.core.modes import (AlphaMode, ControlLaw, EstimatorType, HeadingMode,
                                        Status)
from ipid_controller.core.params import CONTROLLER_PARAMS, spec_table
import numpy as np
import pytest

SPECS = spec_table(CONTROLLER_PARAMS)


@pytest.mark.parametrize('enum,name', [(ControlLaw, 'controller.law'),
                                       (EstimatorType, 'estimator.type'),
                                       (HeadingMode, 'heading.mode'),
                                       (AlphaMode, 'alpha.mode')])
def test_each_enum_has_the_choices_of_its_parameter(enum, name):
    assert sorted(m.value for m in enum) == sorted(SPECS[name].choices)
    default = SPECS[name].default
    assert enum(default) == default and str(enum(default)) == default


def test_every_status_a_step_gives_is_a_status_equal_to_its_string():
    c = Controller(ControllerConfig.from_params({}))
    seen = {c.step(0.0).status}  # no measurement yet
    seen.add(c.step(-1.0).status)  # before the previous step
    seen.add(c.step(math.nan).status)
    t = 0.0
    for k in range(50):
        t = 0.01 * (k + 1)
        seen.add(c.step(t, Measurement(t, 0.0, 0.0)).status)
    c.stop()
    seen.add(c.step(t + 0.01, Measurement(t + 0.01, 0.0, 0.0)).status)
    c.start()
    seen.add(c.step(t + 10.0).status)  # no measurement for 10 s
    assert seen == {Status.WAITING, Status.INVALID_TIME, Status.OK, Status.STOPPED,
                    Status.TIMEOUT}
    for s in seen:
        assert isinstance(s, Status) and s == s.value and f'{s}' == s.value
        assert json.loads(json.dumps({'status': s})) == {'status': s.value}
    path = Controller(ControllerConfig.from_params({'reference.type': 'path'}))
    path.step(0.0, Measurement(0.0, 0.0, 0.0))
    assert path.step(0.01, Measurement(0.01, 0.0, 0.0)).status == 'no_path'


def test_statuses_in_the_offline_loop_compare_as_strings():
    res = run_closed_loop({}, {}, 1.0, 0)
    status = np.asarray(res['status'])
    assert status.dtype.kind == 'U' and np.count_nonzero(status == 'ok') > 90
