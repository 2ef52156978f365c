format: can
vehicle_id: genesis
speed: {dbc: ../../../shared/data/can/dbc/opendbc_hyundai_kia_generic.dbc, message: EMS11, signal: VS}
