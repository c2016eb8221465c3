"""Bus and decoding, no physics: open a python-can bus, decode frames through the
DBC, keep each joint's latest sample with its timestamp and rolling counter, count
and drop what is malformed."""
