# hev_ems paper-style vehicle (the default until 2026-12-24): a mid-size parallel HEV
# (engine + automated 5-speed gearbox, electric motor on the gearbox output shaft through its
# own gear set, Li-ion battery), the topology of
# Fig. 1 of the reference paper, in the paper's model: one Willans line per speed, constant motor
# and battery efficiencies, free starts. The default, config/vehicle.yaml, is the same car with
# convex loss maps and a start cost. All values are SI (speeds in rad/s; rpm in the comments).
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
# Here the engine is scaled to a 1.6 l, 88 kW unit so that the vehicle can drive every cycle on
# the engine alone, and the motor to 35 kW, between [2] and its larger siblings.
name: hev_ems mid-size parallel HEV (paper-style Willans maps)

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
  willans_efficiency: [0.40, 0.41, 0.42, 0.42, 0.41, 0.40, 0.39, 0.38]     # e(w), Eq. (1) [1][2]
  drag_torque_n_m: [25.0, 25.5, 26.0, 27.0, 28.0, 29.0, 30.0, 31.0]        # T_0(w), Eq. (1) [1]
  min_speed_rad_s: 94.25             # 900 rpm: lowest speed with the clutch closed
  max_speed_rad_s: 680.68            # 6500 rpm
  fuel_lower_heating_value_j_kg: 42.7e6   # EN 228 gasoline
  fuel_density_kg_m3: 745.0

motor:
  # 0, 1000, 2000, 4000, 6000, 8000, 10000, 12000 rpm
  speed_table_rad_s: [0.0, 104.72, 209.44, 418.88, 628.32, 837.76, 1047.2, 1256.6]
  max_torque_n_m: [200.0, 200.0, 167.0, 83.6, 55.7, 41.8, 33.4, 27.9]  # 35 kW above 1670 rpm [2]
  max_power_w: 35000.0
  motor_efficiency: [0.80, 0.87, 0.91, 0.93, 0.93, 0.92, 0.91, 0.89]      # eta_m^m(w), Eq. (6)
  generator_efficiency: [0.80, 0.87, 0.91, 0.93, 0.93, 0.92, 0.91, 0.89]  # eta_m^g(w), Eq. (6)
  max_speed_rad_s: 1256.6            # 12000 rpm
  gear_ratio: 2.5                    # 9700 rpm at 120 km/h
  gear_efficiency: 0.97              # eta_gb,m, Eq. (9)

battery:
  energy_capacity_j: 5.76e6          # 1.6 kWh usable [2]
  charge_efficiency: 0.95            # eta_b^c, Eq. (12)
  discharge_efficiency: 0.95         # eta_b^d, Eq. (12)
  auxiliary_power_w: 400.0           # P_aux, Eq. (11): 12 V loads, pumps, fans
