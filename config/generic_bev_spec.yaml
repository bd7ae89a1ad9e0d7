# A battery-electric compact described by its spec sheet only (2016 Nissan Leaf 24 kWh class:
# 80 kW / 254 N·m motor, reductor 7.94, 24 kWh 360 V pack), with the generic motor and battery
# of energy_models.generic (docs/calibration.md). Compare with bev_compact.yaml, whose loss
# coefficients and OCV table were written by hand:
# `vehicle-energy simulate -c generic_bev_spec -c bev_compact --explain`.
/**:
  ros__parameters:
    vehicle:
      name: compact BEV from spec sheet
      powertrain: bev
      mass_kg: 1477.0
      rotating_mass_kg: 40.0
      wheel_radius_m: 0.316
      drivetrain_efficiency: 0.97
    road_load: {model: physical, drag_coefficient: 0.28, frontal_area_m2: 2.28,
                rolling_coefficient: 0.0085, air_density_kgpm3: 1.2}
    motor:
      model: generic
      machine_type: pm              # interior permanent-magnet synchronous machine
      inverter: igbt
      rated_power_w: 80000.0        # peak power
      k_m7: 254.0                   # peak torque (base speed = 80 kW / 254 N·m)
      # losses from the size rules of energy_models.generic (peak 95.9 %); give
      # peak_efficiency: 0.95 to set the copper term from a published peak instead
      max_speed_radps: 1088.0
      gear_ratio: 7.94
      regen_min_speed_mps: 1.4
    electrical: {aux_power_w: 300.0}
    charger: {efficiency: 0.90, power_w: 6600.0}   # 6.6 kW on-board charger
    battery:
      model: circuit
      chemistry: nmc                # OCV curve, R·Ah per cell, cell voltage limits
      nominal_voltage_v: 360.0
      energy_kwh: 24.0
      soc_init: 0.9
      soc_min: 0.05
      soc_max: 0.95
      max_discharge_power_w: 90000.0
      max_charge_power_w: 50000.0
