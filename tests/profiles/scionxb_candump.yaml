format: can
vehicle_id: scion-xb
speed: {dbc: ../../../shared/data/can/dbc/opendbc_toyota_prius_2010_pt.dbc, message: SPEED, signal: SPEED}
