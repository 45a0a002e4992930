"""Celery worker (arrives with issue 3)."""
