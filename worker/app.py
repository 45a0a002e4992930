"""The one Celery app of the workers: ``celery -A dockanywhere.worker.app worker -Q augment,train,sim``.

Configured from the same settings and :func:`service.queue.celery_config` as the
API's client, so routing and delivery guarantees are defined once.
"""

from __future__ import annotations

from dockanywhere.service.queue import make_celery
from dockanywhere.service.settings import get_settings

app = make_celery(get_settings(), "dockanywhere-worker")
app.conf.include = ["dockanywhere.worker.tasks"]
