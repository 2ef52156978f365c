# An illustrative low-power vehicle for GTR 15 class 1 (PMR = 8 kW / 1000 kg = 8 W/kg ≤ 22): not a real model.
# Used by `equicycle cycles downscale wltc --vehicle data/vehicles/wltc-class1-example.yaml` (docs/regulation.md).
mass_kg: 1000
cd: 0.36
frontal_area_m2: 2.2
cr: 0.012
rated_power_kw: 8.0
rated_power_source: "illustrative example (docs/regulation.md), not a real model"
