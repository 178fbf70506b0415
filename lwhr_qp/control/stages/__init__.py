"""The control step's stages: plain functions over named record fields, compiled by numba.

Each per-step formula of the controller has its one home in one of these modules and runs either
as Python (the readable reference) or compiled (:func:`lwhr_qp.control.stages.jit.load`); the
compiled loop (:mod:`lwhr_qp.control.loop`) is their composition, and the Python API calls the
same functions.

* :mod:`.jit`: the one marker (``@stage``), compilation, cache stamp and :func:`~.jit.uncompiled`;
* :mod:`.terrain`: the map's height, slope, steepest ramp ahead and level test, the rim clearance, the
  drop-ahead test;
* :mod:`.state`: MuJoCo -> Pinocchio, and the state assembly (M, CoM, contacts, contact Jacobians);
* :mod:`.contact`: the contact estimate (rim clearance, hysteresis, landing weights and window);
* :mod:`.ground`: without a map, the ground sensed under each wheel (its height, slope and the
  clearance the contact estimate reads).
* :mod:`.task`: the task layer, eqs. (29)-(31), the set / re-set (18), the forward command
  (Sec. IV-B), eq. (23) and the position task (32);
* :mod:`.shaping`: the friction-aware task layer (the cone caps, the shaped re-set wrench, the capped
  forward command with the ramp preview, the height rate on a long ramp);
* :mod:`.distribution`: the closed form (19)-(21), the terrain frames, the cone test, the force
  QP's rows and answer, the projection into the cones;
* :mod:`.maps`: the actuation maps (22), (26)-(27) and the motor limits;
* :mod:`.logrow`: the log row's layout and its floats;
* :mod:`.back_record`: the back half's named record (task layer, distribution, maps);
* :mod:`.compose`: the back half's compositions (task layer + distribution; actuation);
* :mod:`.consts`: the constants the stages read as globals.
"""
