format: can
vehicle_id: civic-type-r
speed: {dbc: ../../../shared/data/can/dbc/opendbc_honda_civic_hatchback_ex_2017_can_generated.dbc, message: ENGINE_DATA, signal: XMISSION_SPEED}
