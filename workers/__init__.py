"""Celery workers: labelling (``label`` queue), training, mining, evaluation and scheduled retraining
(``train`` queue). Job state lives in the model store's ``jobs`` table; see ``workers.jobs``.

Producers use ``workers.submit`` (no task code imported); workers run ``workers.app:app``.
"""
