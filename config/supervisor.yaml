# Parameters of the hev_ems_supervisor node (ros2 run hev_ems hev_ems_supervisor
# --ros-args --params-file config/supervisor.yaml). These are also the node's defaults.
# All can be changed at run time (ros2 param set); bad values are refused with a reason.
hev_ems_supervisor:
  ros__parameters:
    horizon_steps: 120          # H: steps planned ahead; a longer received horizon is cut
    time_step_s: 1.0            # Ts of the horizons [s]
    threshold_tol: 0.001        # TB-LP bisection tolerance (relative price bracket)
    threshold_rule: price       # price | paper (Algorithm 1 of the paper)
    time_budget_s: 0.1          # wall time allowed per step [s]
    min_energy_frac: 0.2        # E_b,min / capacity
    max_energy_frac: 0.8        # E_b,max / capacity
    target_mode: price          # price | fixed | reference
    target_frac: 0.5            # E_b,target / capacity (the reference in reference/price mode)
    reference_time_constant_s: 600.0  # tau of the reference mode [s]
    # Price mode: each horizon's final energy is valued at lambda [J fuel / J battery]:
    # lambda = filtered base + K_p e + K_i integral(e), e = (E_ref - E_b) / capacity,
    # E_ref = target - price_kinetic_weight x kinetic energy (hev_ems/online/price.py).
    # price_default: the multiplier of NEDC's charge-sustaining offline optimum (window
    # [0.2, 0.8], 0.5 -> 0.5): 3.05 on the default car, 3.03 on the paper-style one (where a
    # constant lambda of 3.00 ends NEDC at 0.42, 3.05 at 0.59).
    # K_p 1 and the end credit 1 since 2026-12-24, with the convex default car (K_p 2, credit 0
    # before; README, "Online: the price terminal condition").
    price_default: 3.0          # lambda_0 [-]
    price_gain_p: 1.0           # K_p [-]
    price_gain_i: 0.003         # K_i [1/s]
    price_gain_cubic: 0.0       # K_3 on e^3 [-] (300: closer to target_frac, more fuel; README)
    price_time_constant_s: 600.0  # tau of the preview-price filter [s]
    price_preview_weight: 1.0   # w: weight of the horizon's relaxed-LP price in the base [-]
    price_preview_time_s: 120.0 # T_w: a preview of T s weighs w T^4 / (T^4 + T_w^4) [s]
    price_kinetic_weight: 0.5   # share of the kinetic energy expected back by braking [-]
    price_end_credit: 1.0       # start cost only: a run paying at a full horizon's end counts
                                # as lasting as long again (its extra gain <= one start) [-]
    k_eps: 100.0                # slack penalty k_eps, Eq. (36) [J/J]
    backend: fast               # fast | highs
    strategy: tblp              # tblp | ecms
    vehicle_config: ''          # vehicle YAML ('' = the package's config/vehicle.yaml)
    max_input_age_s: 2.0        # inputs older than this (ROS clock) are stale [s]

    # --- the node (issue 12): lifecycle, heartbeat, step rule, QoS -------------------------
    autostart: true             # configure and activate at start-up (false: wait for
                                # ros2 lifecycle set /hev_ems_supervisor configure/activate)
    heartbeat_rate_hz: 1.0      # /diagnostics heartbeat on the steady clock, in every state [Hz]
    input_sync_window_s: 0.05   # one step's inputs are sent within this; a later input starts a
                                # new step and an incomplete one is skipped (0: off) [s]
    # QoS of the inputs and outputs (read at configure). The defaults are what the bags record
    # as offered_qos_profiles (keep_last, volatile): reliable, depth 10. best_effort inputs
    # also accept a reliable publisher; reliable inputs refuse a best_effort one.
    input_reliability: reliable   # reliable | best_effort
    input_depth: 10               # keep-last depth [messages]
    output_reliability: reliable  # reliable | best_effort
    output_depth: 10              # keep-last depth [messages]
