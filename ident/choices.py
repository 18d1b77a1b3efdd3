"""Names the ``ident`` command line offers as choices, importable without numpy or scipy.

The parser (:mod:`ident.cli`) needs them before any computation, and ``ident --help``
must not pay for the numerical modules that use them (:mod:`ident.orse`,
:mod:`ident.preprocess`), so they live here and those modules import them.
"""

#: the ``--preprocess`` presets (:mod:`ident.preprocess`)
PRESETS = ("paper", "none", "detrend", "mean")

#: ``block_rows`` value asking a sweep for the paper's ``q = 5 n`` at every order
#: (:func:`ident.orse.sweep_block_rows`)
PER_ORDER = "5n"

# ---- ``ident design`` (:mod:`ident.design`) ------------------------------------------------
#: the rig's hub-angle output, tracked by default
ANGLE = "hub_angle_v"
#: the rig's strain outputs, weighted together by ``q_strain`` on the command line
STRAINS = ("base_strain_v", "mid_strain_v")
TRACKING = ("integral", "feedforward")


#: the default weights of ``ident design`` (and of ``rig reproduce``'s control section), per V^2.
#: Chosen by measurement on the simulated rig (docs/controller-file.md, "The defaults"): a
#: stiff angle with a leaky integral (below) brings the hub in without overshoot, so it is not
#: left stuck by the gear's friction beyond the target and then pushed through it
DEFAULT_Q_ANGLE, DEFAULT_Q_STRAIN, DEFAULT_R_EFFORT, DEFAULT_Q_INTEGRAL = 700.0, 35.0, 1.0, 1500.0
#: the estimator's default noise (V): the potentiometer trusted most, the others less
DEFAULT_PROCESS_NOISE, DEFAULT_ANGLE_NOISE, DEFAULT_OTHER_NOISE = 1.0, 0.005, 0.05
#: the estimator's default white disturbance on every state of the model (standard deviation,
#: V: each scaled to move the outputs by this much): model uncertainty, so that the estimate of
#: a mode the command hardly drives (an identified model's spurious, lightly damped pairs)
#: follows the measurements
DEFAULT_STATE_NOISE = 0.0005
#: the corner of the command's first-order roll-off, Hz (None: no roll-off)
DEFAULT_ROLLOFF_HZ: float | None = 4.0
#: the time constant of the integral's leak, s (None: a pure integrator). A pure integrator
#: hunts through the gear's Coulomb friction and backlash: with the hub stuck a little off
#: the reference it ramps the command until the friction breaks away and the arm is jerked;
#: the leak's integral settles at a finite value instead, so the command stops moving
DEFAULT_INTEGRAL_LEAK_S: float | None = 1.0



#: what :func:`ident.fit` estimates a model for (its ``focus``, ``ident fit --focus``)
FOCUS_CHOICES = ("simulation", "prediction")
