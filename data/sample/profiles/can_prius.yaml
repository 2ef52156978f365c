# derived CAN sample: CMAP trip encoded as Toyota Prius SPEED frames (candump/BLF/ASC/TRC)
name: prius-speed
format: auto
vehicle_id: derived-prius
tags: {vehicle_type: car, derived: true}
include: ["*.log", "*.blf", "*.asc", "*.trc"]
speed: {dbc: ../can/opendbc_toyota_prius_2010_pt.dbc, message: SPEED, signal: SPEED}
