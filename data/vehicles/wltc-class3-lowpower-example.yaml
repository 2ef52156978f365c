# An illustrative low-power class 3 vehicle (PMR = 52 kW / 1500 kg = 34.7 W/kg > 34) on paper D's body: not a real model.
base: paper-d
mass_kg: 1500
rated_power_kw: 52.0
rated_power_source: "illustrative example (docs/regulation.md), not a real model"
