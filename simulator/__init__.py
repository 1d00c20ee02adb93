"""The FRTM strain simulator: ring model, contact, sensors, measurement chain, scenarios.

Modules
-------
``frtm``      the ring's steady-state closed form (Eqs. 5-15): modal tables, strain Fourier
              coefficients, displacements, rim forces (Eqs. 3-4).
``contact``   the contact patch: patch laws (fixed, self-consistent), the brush model
              (Eq. 10) and the line loads (Eqs. 9, 11): ``ContactParams``, ``line_loads``.
``scenario``  ``Segment``, ``MeasurementParams``, ``Scenario``; YAML scenarios and the
              built-ins (``BUILTIN_SCENARIOS``, ``load_scenario``, ``scenario_from_dict``).
``generate``  ``simulate(scenario, seed)`` -> ``SimulationResult`` (strain record, truth,
              ADC counts); the truth table CSV (``write_truth_csv``, ``read_truth_csv``,
              ``truth_for_time``).

The quarter bridge and ADC math lives in :mod:`itire.daq.bridge` (shared with the DAQ).
"""
