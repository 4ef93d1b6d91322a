# hev_ems default vehicle (since 2026-12-24; issue 11): a mid-size parallel HEV
# (engine + automated 5-speed gearbox, electric motor on the gearbox output shaft through its
# own gear set, Li-ion battery), the topology of
# Fig. 1 of the reference paper, with convex piecewise-linear loss maps and a start cost. The
# paper's model (one Willans line, constant efficiencies, free starts) on the same chassis is
# config/vehicle-paper.yaml. All values are SI (speeds in rad/s; rpm in the comments).
#
# The set is a representative composite built from public data, not one real car:
#  [1] L. Guzzella, A. Sciarretta, "Vehicle Propulsion Systems", 3rd ed., Springer 2013:
#      Willans engine model (ch. 5.3), typical Willans slope e ~ 0.4 and friction mean effective
#      pressure ~ 1-1.5 bar for SI engines (drag torque T_0 = p_me0 V_d / (4 pi)).
#  [2] Hyundai Motor, Ioniq Hybrid press kit (2016): 1.6 GDi Kappa engine with 40 % peak thermal
#      efficiency, 32 kW / 170 N m motor, 1.56 kWh Li-ion polymer battery, 6-speed DCT.
#  [3] Toyota, 2ZR-FXE 1.8 l Atkinson engine (Prius 2009-2015): 73 kW, 142 N m, ~38 % peak
#      brake thermal efficiency.
#  [4] UN ECE Regulation No. 83, Annex 4a: NEDC road-load and test-mass conventions.
#  [5] Typical C-segment data (VW Golf VII, Toyota Corolla E210): test mass ~1500-1650 kg,
#      c_d ~ 0.27-0.30 at 2.2 m2 frontal area (c_d A ~ 0.60-0.66 m2), tyres 205/55 R16
#      (dynamic radius ~0.316 m), rolling coefficient ~0.009 for low-rolling-resistance tyres.
#  [6] G. P. Merker, R. Teichmann (eds.), "Grundlagen Verbrennungsmotoren", 7th ed., Springer
#      2014 (engine maps): the BSFC minimum of SI engines lies at about 2/3-3/4 of full-load
#      torque and mid speed; full-load enrichment raises BSFC markedly.
#  [7] U.S. EPA (NVFEL) engine benchmarking maps of naturally aspirated 2.0-2.5 l SI engines,
#      published for the ALPHA model: best brake thermal efficiency of about 36-37 % near 2/3
#      load and 2000-3000 rpm, lower at full load; a 1.6 l unit is taken 1-2 points lower.
#  [8] The start cost is issue 11's figure, about 5 g of fuel per start: deliberately high
#      (a warm restart burns far less fuel), it also stands for wear and emissions.
#  [9] T. A. Burress et al., "Evaluation of the 2010 Toyota Prius hybrid synergy drive
#      system", ORNL/TM-2010/253: PMSM efficiency 90-96 % over most of the map, falling at high
#      torque and low speed.
# [10] O. Tremblay, L.-A. Dessaint, "Experimental validation of a battery dynamic model for EV
#      applications", World Electric Vehicle Journal 3 (2009): internal-resistance model;
#      HEV packs of 200-300 V with 0.1-0.3 ohm (e.g. Hyundai Ioniq Hybrid 240 V, 1.56 kWh [2]).
# Here the engine is scaled to a 1.6 l, 88 kW unit so that the vehicle can drive every cycle on
# the engine alone, and the motor to 35 kW, between [2] and its larger siblings.
name: hev_ems mid-size parallel HEV (default, convex maps)

chassis:
  mass_kg: 1600.0                  # test mass incl. driver [5]
  rotational_inertia_factor: 0.05  # wheels, drivetrain and rotors as 5 % extra mass [1]
  rolling_coefficient: 0.009       # [5]
  drag_area_m2: 0.62               # c_d 0.28 x 2.21 m2 [5]
  air_density_kg_m3: 1.20          # 20 degC, sea level
  wheel_radius_m: 0.316            # 205/55 R16 dynamic radius [5]
  gravity_m_s2: 9.81

gearbox:
  ratios: [3.60, 2.05, 1.37, 1.03, 0.83]  # automated 5-speed (AMT) [5]
  efficiency: 0.96                        # eta_gb,e, Eq. (4)
  final_drive_ratio: 3.94
  final_drive_efficiency: 0.97            # eta_fd, Eq. (15)

engine:
  # 1000, 1500, 2000, 3000, 4000, 5000, 6000, 6500 rpm
  speed_table_rad_s: [104.72, 157.08, 209.44, 314.16, 418.88, 523.60, 628.32, 680.68]
  max_torque_n_m: [112.0, 128.0, 140.0, 150.0, 155.0, 150.0, 140.0, 128.0]  # 88 kW at 6000 rpm
  # Part load: the Willans line (slope 1/e, drag T_0); above 2/3 of full load a steeper segment
  # (mixture enrichment, knock-limited spark timing [6][7]): best brake efficiency 0.31-0.36 at
  # 2/3 load, 0.29-0.33 at full load, the BSFC-map shape of a 1.6 l port/GDI engine [6][7].
  willans_efficiency: [0.44, 0.45, 0.46, 0.46, 0.45, 0.44, 0.43, 0.42]     # e(w), Eq. (1) [1][6]
  drag_torque_n_m: [25.0, 25.5, 26.0, 27.0, 28.0, 29.0, 30.0, 31.0]        # T_0(w), Eq. (1) [1]
  min_speed_rad_s: 94.25             # 900 rpm: lowest speed with the clutch closed
  max_speed_rad_s: 680.68            # 6500 rpm
  fuel_lower_heating_value_j_kg: 42.7e6   # EN 228 gasoline
  fuel_density_kg_m3: 745.0
  fuel_segments:   # P_f >= slope P_e + intercept_w when on (speeds as speed_table_rad_s)
    - slope: [3.93263, 3.60243, 3.5319, 3.56917, 3.72625, 3.81378, 3.85382, 3.85301]
      intercept_w: [-7028.9169, -9599.31089, -14707.67575, -25393.50584, -39037.1976,
                    -46179.56943, -45784.45108, -35263.3888]
  start_fuel_j: 213500.0           # 5 g of fuel per start (42.7 MJ/kg) [8]
  # min_on_time_s: 10.0           # optional minimum on-time [s] (0 or absent: none; README)

motor:
  # 0, 1000, 2000, 4000, 6000, 8000, 10000, 12000 rpm
  speed_table_rad_s: [0.0, 104.72, 209.44, 418.88, 628.32, 837.76, 1047.2, 1256.6]
  max_torque_n_m: [200.0, 200.0, 167.0, 83.6, 55.7, 41.8, 33.4, 27.9]  # 35 kW above 1670 rpm [2]
  max_power_w: 35000.0
  # PMSM map shape [9]: 0.85-0.95 up to half of the speed's peak power, falling to 0.79-0.91 at
  # peak power (copper losses grow with the square of the torque), both as motor and generator.
  motor_efficiency: [0.85, 0.90, 0.94, 0.95, 0.95, 0.94, 0.93, 0.91]      # eta_m^m(w), Eq. (6)
  generator_efficiency: [0.85, 0.90, 0.94, 0.95, 0.95, 0.94, 0.93, 0.91]  # eta_m^g(w), Eq. (6)
  electric_segments:  # P_m,dc >= slope P_m + intercept_w: above half power, motor and generator
    - slope: [1.17647, 1.26984, 1.18336, 1.14517, 1.14517, 1.15839, 1.17192, 1.19995]
      intercept_w: [0.0, -1662.22222, -2090.39445, -1619.4332, -1619.31401, -1654.84634,
                    -1690.29745, -1768.3466]
    - slope: [0.85, 0.78, 0.84, 0.87, 0.87, 0.86, 0.85, 0.83]
      intercept_w: [0.0, -1256.64, -1748.824, -1400.0, -1399.89696, -1400.0, -1399.0592, -1400.0]
  max_speed_rad_s: 1256.6            # 12000 rpm
  gear_ratio: 2.5                    # 9700 rpm at 120 km/h
  gear_efficiency: 0.97              # eta_gb,m, Eq. (9)

battery:
  energy_capacity_j: 5.76e6          # 1.6 kWh usable [2]
  # Internal-resistance model [10]: open-circuit voltage U = 250 V, R = 0.2 ohm (a 1.6 kWh
  # Li-ion pack of about 68 cells), P_i = U (U - sqrt(U^2 - 4 R P_b)) / (2 R), as chords through
  # P_b = -35, -12, 0, 12, 35 kW: the two inner chords are the efficiencies below, the outer
  # two the segments (0.96 at 12 kW, 0.87 at 35 kW discharging, 0.91 at 35 kW charging).
  charge_efficiency: 0.96429         # eta_b^c, Eq. (12): the chord of [-12, 0] kW
  discharge_efficiency: 0.96         # eta_b^d, Eq. (12): the chord of [0, 12] kW
  internal_segments:  # P_i >= slope P_b + intercept_w: the chords of [-35, -12] and [12, 35] kW
    - {slope: 0.8782, intercept_w: -1033.124}
    - {slope: 1.20267, intercept_w: -1932.036}
  auxiliary_power_w: 400.0           # P_aux, Eq. (11): 12 V loads, pumps, fans
