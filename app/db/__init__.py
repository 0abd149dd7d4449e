"""Persistence: ORM models, engine and session factories, repository queries."""
