"""The HTTP API: dependencies, limits and one router per resource."""
