"""Pydantic contracts of the HTTP API."""
