"""Prometheus metrics through ``prometheus_client``, in a registry owned by each app.

=============================================  ==========  ==================================
Metric                                         Type        Labels
=============================================  ==========  ==================================
``retarget_http_requests_total``               counter     route, method, status
``retarget_http_request_duration_seconds``     histogram   route
``retarget_stage_duration_seconds``            histogram   stage (decode, importance, mesh,
                                                           solve, render, encode, pipeline,
                                                           work, queue)
``retarget_rejections_total``                  counter     reason (the problem slug)
``retarget_workers_lost_total``                counter     (worker processes that died)
``retarget_queue_depth``                       gauge       (jobs waiting for a worker)
``retarget_jobs_in_flight``                    gauge       (running + queued + timed out
                                                           but still running)
``retarget_pool_workers``                      gauge
``retarget_queue_capacity``                    gauge
``retarget_ready``                             gauge       (1 when /readyz says ready)
=============================================  ==========  ==================================

``route`` is the route's path template (``/retarget``), ``unmatched`` for unknown paths,
so the label set stays small whatever clients send. One process, one set of numbers:
with several replicas, Prometheus scrapes and sums each.

Each `Metrics` has its own ``CollectorRegistry`` (not the library's global one), so two
apps in one process (the tests make many) count apart. The ``_created`` series that
``prometheus_client`` adds to counters and histograms are disabled: in the 0.0.4 text
format served here they are extra gauge families (``retarget_http_requests_created``...),
one per label set, that the hand-written exposition never had and that scrapers would
store as new series; `disable_created_metrics` is process-wide, which is fine for the
service process that owns it.
"""

from __future__ import annotations

from collections.abc import Callable

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram
from prometheus_client import disable_created_metrics as _disable_created_metrics
from prometheus_client.exposition import CONTENT_TYPE_PLAIN_0_0_4

__all__ = ["BUCKETS", "CONTENT_TYPE", "Metrics"]

_disable_created_metrics()

#: The text exposition format 0.0.4, which `generate_latest` writes.
CONTENT_TYPE = CONTENT_TYPE_PLAIN_0_0_4

#: Request / stage duration buckets, seconds.
BUCKETS: tuple[float, ...] = (0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0,
                              30.0, 60.0)


class Metrics:
    """The service's metrics over ``registry`` (a new one by default); thread-safe."""

    def __init__(self, registry: CollectorRegistry | None = None) -> None:
        self.registry = registry if registry is not None else CollectorRegistry()
        self.requests = Counter("retarget_http_requests_total",
                                "HTTP requests by route, method and status.",
                                ("route", "method", "status"), registry=self.registry)
        self.request_duration = Histogram("retarget_http_request_duration_seconds",
                                          "HTTP request duration by route.", ("route",),
                                          buckets=BUCKETS, registry=self.registry)
        self.stage_duration = Histogram("retarget_stage_duration_seconds",
                                        "Duration of the stages of a job, and its wait for "
                                        "a worker (stage=queue).", ("stage",),
                                        buckets=BUCKETS, registry=self.registry)
        self.rejections = Counter("retarget_rejections_total",
                                  "Requests answered with a problem, by reason.", ("reason",),
                                  registry=self.registry)
        self.workers_lost = Counter("retarget_workers_lost_total",
                                    "Worker processes that died (each replaced at once).",
                                    registry=self.registry)

    def gauge(self, name: str, doc: str, read: Callable[[], float]) -> Gauge:
        """Register a gauge whose value is ``read()`` at each scrape."""
        gauge = Gauge(name, doc, registry=self.registry)
        gauge.set_function(read)
        return gauge

    def observe_request(self, route: str, method: str, status: int, seconds: float) -> None:
        """Count one HTTP request and its duration."""
        self.requests.labels(route, method, str(status)).inc()
        self.request_duration.labels(route).observe(seconds)

    def observe_stages(self, timings: dict[str, float]) -> None:
        """Record the stage durations (seconds) of one job."""
        for stage, seconds in timings.items():
            self.stage_duration.labels(stage).observe(seconds)

    def reject(self, reason: str) -> None:
        """Count one request answered with the problem ``reason``."""
        self.rejections.labels(reason).inc()
