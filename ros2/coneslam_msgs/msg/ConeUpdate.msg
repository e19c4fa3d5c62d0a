# coneslam_msgs/msg/ConeUpdate: generated from firmware/dds/idl/coneslam_msgs.idl by
# `python -m harness.bags gen-msgs`; do not edit (harness/tests/test_bags.py regenerates and diffs it).

# flag
uint8 NEW=0
uint8 UPDATED=1
uint8 REMOVED=2
# tag (the values of cs_tag_t)
uint8 TAG_UNKNOWN=0
uint8 TAG_BLUE=1
uint8 TAG_YELLOW=2
uint8 TAG_ORANGE=3
uint8 TAG_BIG_ORANGE=4

# landmark id, stable for the landmark's life
uint32 id
# map frame, m
float64 x
float64 y
# ConeUpdate_Constants::TAG_*
uint8 tag
# ConeUpdate_Constants::NEW / UPDATED / REMOVED
uint8 flag
# row-major 2x2 over (x, y), m^2
float64[4] covariance
