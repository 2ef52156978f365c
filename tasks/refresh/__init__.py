"""Refreshing the fleet database from a landing folder: steps and their Prefect tasks."""
