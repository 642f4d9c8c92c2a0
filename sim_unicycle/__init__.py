"""Unicycle simulator node (eq. (1) of the paper) for ipid_controller."""
