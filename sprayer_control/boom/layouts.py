"""The full-boom controller's settings for each sensor layout, measured on the field courses.

What the field crossings of docs/boom-field-courses.md found for the three- and the
five-sensor layouts, as FULL_BOOM_PARAMS values by name over the parameters' defaults: the
simulated crossings (``sprayer_sim.loops.boom_field``) run them, and the node's parameter
files are generated from them (``config/full_boom.yaml``, ``config/full_boom_five.yaml``;
``make docs``), so that a machine runs the settings the tables measured.
"""

from sprayer_control.boom.full_supervisor import default_frame_ids

#: The five-sensor layout's low-pass on the ground's part of the lift's deviation [s]
#: (FullBoomController's lift_ground_filter_s; docs/boom-field-controller.md): on the
#: random field the chassis already follows the ground under the boom, and a linear lift
#: answering it amplified the roughness at 1-2 Hz.
LIFT_GROUND_FILTER_S = 3.0
#: The five-sensor layout's share of the width fit's weight on the tip sensors
#: (FullBoomController's width_fit_end_share; docs/boom-field-courses.md): the width alone
#: left the tips worse than per_wing's on the undulating course.
WIDTH_FIT_END_SHARE = 0.2
#: The five-sensor layout's settings chosen by hand on the undulating course (seeds 0-2, 15
#: and 26 km/h: docs/boom-field-courses.md): the wings' gains 2.5 times, the roll's 0.02
#: (0.4 times the default: five sensors tell the roll from the wings' folds only by the
#: middles' share), a linear lift, the boom regulated to its shapes' fit over the width of
#: the ground interpolated between the sensors (``ground_fit`` 'width'). The field
#: tuning starts from them (:data:`TUNING_STARTS`).
FIVE_HAND_SET = {'wing_gain_scale': 2.5, 'roll_gain_scale': 0.02, 'lift_band_m': 0.0,
                 'ground_fit': 'width', 'width_fit_end_share': WIDTH_FIT_END_SHARE,
                 'lift_ground_filter_s': LIFT_GROUND_FILTER_S}
#: The five-sensor gains the field PSO found (docs/boom-field-tuning.md#the-field-cost):
#: ``sprayer-boom-field --tune five.yaml --relative --terrains undulating,terraces,random
#: --sensors five --target-m 0.7 --seed 10 --particles 16 --iterations 10`` (seed 10 of
#: the undulating course and the random field, and the terraces, at 15 and 26 km/h, each
#: crossing's RMSD relative to per_wing's), from FIVE_HAND_SET.
FIVE_FIELD_TUNED = {'kp': 0.598667271448791, 'ki': 0.9890602759582198,
                    'kd': 0.23772635811132653, 'roll_gain_scale': 0.017249792819921228,
                    'wing_gain_scale': 1.2464907486207804}
#: The five-sensor layout's wing gain scale (FullBoomController's wing_gain_scale) in place
#: of the field PSO's 1.25 (docs/boom-field-courses.md#the-wings-on-short-waves): at 1.25 the
#: wing loop's sensitivity peaks at 1.9 at 1.5-2 Hz, where the random field puts the tips'
#: roughness at 15-26 km/h (1.5 times per_wing's there), and full lost to per_wing on it;
#: at 0.6 it is within 7 % of per_wing's in 1-3 Hz, and 0.6-0.85 score alike on the
#: tuning's seeds 10-12 (the least of them: the least stiff on the short waves).
FIVE_WING_GAIN_SCALE = 0.6
#: The three-sensor layout's settings (docs/boom-field-courses.md#three-sensors-at-per_wing):
#: nothing of a deviation within the lift's and the roll's slow bands, and with the roll on
#: the heights the roll off (:data:`LAYOUT_ROLL_SETTINGS`). Three sensors see the ground at
#: the tips and the centre only, where per_wing's wings and the chassis already follow it:
#: the lift's share within its band moved the whole boom for the wings to follow back, and
#: the roll re-centring the wings' fold through the 0.15 Hz pendulum cost 1.4-2.3 mm RMSD on
#: the undulating course. Beyond the lift's band (a ridge, a riser) the lift acts at full
#: gain.
THREE_SET = {'band_gain': 0.0}
#: A layout's settings for one roll sensing, over the layout's: the three-sensor roll on
#: the heights off, its scale at the parameter's floor (the IMUs' roll keeps its gain: it
#: measures the frame against the slope, not the tips' fold).
LAYOUT_ROLL_SETTINGS = {('three', 'heights'): {'roll_gain_scale': 1e-4}}
#: The sensor layouts [m] and the full controller's settings for each: 'three' (both tips
#: and the centre, the default; THREE_SET) and 'five' (one more at each wing's middle, 6 m
#: out; FIVE_HAND_SET with the field PSO's gains, the wings at FIVE_WING_GAIN_SCALE).
SENSOR_LAYOUTS = {'three': ((-12.0, 0.0, 12.0), THREE_SET),
                  'five': ((-12.0, -6.0, 0.0, 6.0, 12.0),
                           dict(FIVE_HAND_SET, **dict(FIVE_FIELD_TUNED,
                                                      wing_gain_scale=FIVE_WING_GAIN_SCALE)))}


def layout_settings(layout, roll_sensing='heights'):
    """FULL_BOOM_PARAMS values by name for a :data:`SENSOR_LAYOUTS` ``layout``: its sensors'
    ``sensor_y_m`` [m], its settings and, for ``roll_sensing`` ('heights' or 'imu'),
    :data:`LAYOUT_ROLL_SETTINGS`' over them (a new dict)."""
    if layout not in SENSOR_LAYOUTS:
        raise ValueError(f'layout must be one of {tuple(SENSOR_LAYOUTS)}, got {layout!r}')
    y, settings = SENSOR_LAYOUTS[layout]
    return dict(settings, **LAYOUT_ROLL_SETTINGS.get((layout, roll_sensing), {}),
                roll_sensing=roll_sensing, sensor_y_m=tuple(float(v) for v in y))


def layout_parameters(layout):
    """The ``full_boom_controller`` node's parameter values for a :data:`SENSOR_LAYOUTS`
    ``layout`` (its parameter file): :func:`layout_settings` with the roll on the heights,
    and each sensor's default frame id."""
    out = layout_settings(layout)
    out['sensor_frame_ids'] = default_frame_ids(len(out['sensor_y_m']))
    return out
