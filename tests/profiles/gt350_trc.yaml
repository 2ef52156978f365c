format: can
vehicle_id: gt350
speed: {dbc: ../../../shared/data/can/dbc/opendbc_ford_lincoln_base_pt.dbc, message: BrakeSysFeatures, signal: Veh_V_ActlBrk}
