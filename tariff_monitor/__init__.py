"""Capacity-tariff metering and billing for ewh_control."""
