"""HTTP front end and job records: FastAPI app, storage, queue client (no heavy imports)."""

__version__ = "0.1.0"
