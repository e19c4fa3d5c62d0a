# coneslam_msgs/msg/ConeUpdateArray: generated from firmware/dds/idl/coneslam_msgs.idl by
# `python -m harness.bags gen-msgs`; do not edit (harness/tests/test_bags.py regenerates and diffs it).

# frame "map"
std_msgs/Header header
ConeUpdate[] updates
