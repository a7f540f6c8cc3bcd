"""Contracts between stages: artifact record types, the affordance taxonomy, validation."""
