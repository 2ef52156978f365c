format: can
vehicle_id: rav4
speed: {dbc: ../../../shared/data/can/dbc/strym_toyota_rav4_2019.dbc, message: 180, signal: SPEED}
