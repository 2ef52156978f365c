# An illustrative vehicle for GTR 15 class 2 (PMR = 28 kW / 1250 kg = 22.4 W/kg): not a real model.
mass_kg: 1250
cd: 0.34
frontal_area_m2: 2.1
cr: 0.011
rated_power_kw: 28.0
rated_power_source: "illustrative example (docs/regulation.md), not a real model"
