"""``/api/v1/metrics`` (JSON) and ``/metrics`` (Prometheus text format 0.0.4), the same numbers.

``/metrics`` is prometheus-client's exposition of a registry of the app's own
(:class:`PrometheusMetrics`; not the process-global registry, so that several apps in one process,
as in the tests, keep apart):

- real histograms, observed as each pose arrives: ``depthpose_pose_latency_seconds`` (capture to
  pose) per camera and ``depthpose_stage_latency_seconds`` (processing time per frame) per camera
  and stage;
- summaries of the same times in milliseconds over the last ``--window`` poses,
  ``depthpose_pose_latency_ms`` and ``depthpose_stage_latency_ms`` (quantiles 0.5, 0.95, 0.99, and
  ``_count`` / ``_sum`` since the gateway started): the names and quantile samples scraped before;
- the counters and gauges of :meth:`GatewayState.metrics` and :meth:`GatewayState.health`, read
  at each scrape by a custom collector (they come from the services' metrics messages);
- the gateway process's own CPU, memory and file descriptors (``process_*``, prometheus-client's
  process collector) and Python's (``python_info``, ``python_gc_*``).
"""

from __future__ import annotations

import threading
from collections.abc import Iterator

from fastapi import APIRouter, Request
from fastapi.responses import PlainTextResponse
from prometheus_client import CollectorRegistry, Histogram, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.gc_collector import GCCollector
from prometheus_client.platform_collector import PlatformCollector
from prometheus_client.process_collector import ProcessCollector
from prometheus_client.registry import Collector

from depthpose.client import SkeletonPose
from depthpose.messages import PERSON_STATES, REASONS
from depthpose.services.gateway.deps import StateDep
from depthpose.services.gateway.schemas import MetricsReport, Percentiles
from depthpose.services.gateway.state import MAX_CAMERAS, STAGE_TIMINGS, GatewayState

router = APIRouter(tags=["metrics"])

PROMETHEUS_CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"
_QUANTILES = (("0.5", "p50"), ("0.95", "p95"), ("0.99", "p99"))
#: Histogram buckets (seconds): capture to pose is 10-30 ms at 30 fps on 2 cores, a stage 1-15 ms.
POSE_LATENCY_BUCKETS_S = (0.005, 0.01, 0.015, 0.02, 0.025, 0.03, 0.04, 0.05, 0.075, 0.1, 0.25, 0.5, 1.0)
STAGE_LATENCY_BUCKETS_S = (0.001, 0.002, 0.003, 0.005, 0.0075, 0.01, 0.015, 0.02, 0.03, 0.05, 0.1, 0.25)


@router.get("/api/v1/metrics", response_model=MetricsReport, summary="Per camera and stage")
def get_metrics(state: StateDep) -> MetricsReport:
    """Per camera and pipeline stage: frames published, fps, processing time p50/p95/p99, drops
    and rejected messages (counts from the services' metrics messages, timings from the poses);
    and the capture-to-pose latency."""
    return state.metrics()


@router.get(
    "/metrics",
    response_class=PlainTextResponse,
    summary="Prometheus exposition",
    responses={200: {"content": {PROMETHEUS_CONTENT_TYPE: {}}}},
)
def get_prometheus(request: Request) -> PlainTextResponse:
    metrics: PrometheusMetrics = request.app.state.prometheus
    return PlainTextResponse(generate_latest(metrics.registry), media_type=PROMETHEUS_CONTENT_TYPE)


class PrometheusMetrics:
    """The registry of one gateway app: histograms fed by :meth:`observe`, the state's numbers
    collected at each scrape, the process collector.

    Parameters
    ----------
    state : GatewayState
        Whose poses :meth:`observe` sees (the app registers it with ``state.pose_observers``)
        and whose metrics and health are collected at each scrape.
    """

    def __init__(self, state: GatewayState) -> None:
        self.state = state
        self.registry = CollectorRegistry(auto_describe=True)
        self.pose_latency = Histogram(
            "depthpose_pose_latency_seconds",
            "capture-to-pose latency of every pose",
            ["camera"],
            buckets=POSE_LATENCY_BUCKETS_S,
            registry=self.registry,
        )
        self.stage_latency = Histogram(
            "depthpose_stage_latency_seconds",
            "processing time per frame of a stage (features: every frame; lookup, fusion: frames with a person)",
            ["camera", "service"],
            buckets=STAGE_LATENCY_BUCKETS_S,
            registry=self.registry,
        )
        self._lock = threading.Lock()
        #: (camera, service or "" for capture to pose) -> [count, sum in ms], for the summaries.
        self._totals: dict[tuple[str, str], list[float]] = {}
        self.registry.register(_StateCollector(self))
        ProcessCollector(registry=self.registry)
        PlatformCollector(registry=self.registry)
        GCCollector(registry=self.registry)

    def observe(self, pose: SkeletonPose) -> None:
        """Count one pose in the histograms (called on zenoh's thread as it arrives)."""
        camera = pose.camera
        with self._lock:
            self.pose_latency.labels(camera).observe(pose.latency_ms / 1000.0)
            self._add(camera, "", pose.latency_ms)
            for stage, keys in STAGE_TIMINGS.items():
                if (stage == "features" or pose.has_person) and all(k in pose.timings_ms for k in keys):
                    ms = sum(pose.timings_ms[k] for k in keys)
                    self.stage_latency.labels(camera, stage).observe(ms / 1000.0)
                    self._add(camera, stage, ms)
            if len({c for c, _ in self._totals}) > MAX_CAMERAS:
                self._forget(self.state.pose_cameras())

    def _add(self, camera: str, service: str, ms: float) -> None:
        total = self._totals.setdefault((camera, service), [0, 0.0])
        total[0] += 1
        total[1] += ms

    def _forget(self, known: set[str]) -> None:
        """Drop the series of cameras the state keeps no poses for (lock held): poses on ever new
        camera ids must not grow the registry (the state keeps at most MAX_CAMERAS)."""
        for camera, service in [k for k in self._totals if k[0] not in known]:
            del self._totals[(camera, service)]
            try:
                (self.stage_latency.remove(camera, service) if service else self.pose_latency.remove(camera))
            except KeyError:
                pass

    def totals(self, camera: str, service: str) -> tuple[float, float]:
        with self._lock:
            count, total = self._totals.get((camera, service), (0, 0.0))
        return count, total


class _StateCollector(Collector):
    """The state's metrics and health as metric families, read at each scrape."""

    def __init__(self, metrics: PrometheusMetrics) -> None:
        self.metrics = metrics

    def describe(self) -> list[Metric]:
        return []  # the families depend on the cameras: collected at each scrape only

    def collect(self) -> Iterator[Metric]:
        state = self.metrics.state
        report, health = state.metrics(), state.health()
        families: dict[str, Metric] = {}

        def gauge(name: str, help_text: str, labels: tuple[str, ...] = ()) -> GaugeMetricFamily:
            return families.setdefault(name, GaugeMetricFamily(name, help_text, labels=list(labels)))  # type: ignore[return-value]

        def counter(name: str, help_text: str, labels: tuple[str, ...] = ()) -> CounterMetricFamily:
            return families.setdefault(name, CounterMetricFamily(name, help_text, labels=list(labels)))  # type: ignore[return-value]

        def summary(name: str, help_text: str) -> Metric:
            return families.setdefault(name, Metric(name, help_text, "summary"))

        def quantiles(
            name: str, help_text: str, values: Percentiles | None, camera: str, service: str, labels: dict[str, str]
        ) -> None:
            if values is None:
                return
            family = summary(name, help_text)
            for quantile, field in _QUANTILES:
                family.add_sample(name, {**labels, "quantile": quantile}, getattr(values, field))
            count, total = self.metrics.totals(camera, service)
            family.add_sample(f"{name}_count", labels, count)
            family.add_sample(f"{name}_sum", labels, total)

        gauge("depthpose_up", "1 when /health is ok").add_metric([], 1.0 if health.status == "ok" else 0.0)
        gauge("depthpose_zenoh_connected", "1 when the gateway's zenoh session is connected").add_metric(
            [], 1.0 if health.zenoh == "connected" else 0.0
        )
        for camera_health in health.cameras:
            gauge(
                "depthpose_camera_healthy",
                "1 when every required service of the camera is live, none reports a problem (e.g. a stalled "
                "camera) and none is still starting",
                ("camera",),
            ).add_metric(
                [camera_health.camera],
                0.0 if camera_health.missing or camera_health.unhealthy or camera_health.starting else 1.0,
            )
        for camera in report.cameras:
            c = camera.camera
            counter("depthpose_poses", "poses the gateway received", ("camera",)).add_metric([c], camera.poses)
            try:
                in_view = state.people(c).people
            except KeyError:  # forgotten meanwhile
                in_view = []
            for person_state in PERSON_STATES:
                gauge(
                    "depthpose_people",
                    "people in the camera's newest frame: tracked (a skeleton each), detected (seen, not tracked), "
                    "hidden (kept for a moment)",
                    ("camera", "state"),
                ).add_metric([c, person_state], sum(p.state == person_state for p in in_view))
            if camera.pose_fps is not None:
                gauge("depthpose_pose_fps", "poses per second over the last seconds", ("camera",)).add_metric(
                    [c], camera.pose_fps
                )
            quantiles(
                "depthpose_pose_latency_ms",
                "capture-to-pose latency over the last poses, ms",
                camera.latency_ms,
                c,
                "",
                {"camera": c},
            )
            for stage in camera.stages:
                key = [c, stage.service]
                both = ("camera", "service")
                gauge("depthpose_service_instances", "live instances of a service (liveliness)", both).add_metric(
                    key, stage.instances
                )
                if stage.reporting:
                    counter("depthpose_stage_published", "messages a stage published", both).add_metric(
                        key, stage.frames
                    )
                    counter("depthpose_stage_dropped", "input messages a stage dropped unprocessed", both).add_metric(
                        key, stage.dropped
                    )
                    counter(
                        "depthpose_stage_dropped_warmup", "input messages a stage dropped before its first output", both
                    ).add_metric(key, stage.dropped_warmup)
                    received = counter(
                        "depthpose_stage_received", "messages a stage received, per input", (*both, "input")
                    )
                    for source, n in stage.received.items():
                        received.add_metric([*key, source], n)
                    rejected = counter(
                        "depthpose_stage_rejected", "input messages a stage rejected, per reason", (*both, "reason")
                    )
                    for reason in sorted({*REASONS, *stage.rejected_by_reason}):  # every reason, 0 too
                        rejected.add_metric([*key, reason], stage.rejected_by_reason.get(reason, 0))
                if stage.fps is not None:
                    gauge("depthpose_stage_fps", "messages a stage publishes per second", both).add_metric(
                        key, stage.fps
                    )
                quantiles(
                    "depthpose_stage_latency_ms",
                    "processing time per frame over the last poses, ms",
                    stage.latency_ms,
                    c,
                    stage.service,
                    {"camera": c, "service": stage.service},
                )
        gateway = report.gateway
        rejected = counter("depthpose_gateway_rejected", "invalid messages the gateway ignored", ("kind",))
        for kind, n in gateway.rejected.items():
            rejected.add_metric([kind], n)
        gauge("depthpose_gateway_websocket_clients", "WebSocket clients connected").add_metric(
            [], gateway.websocket_clients
        )
        counter(
            "depthpose_gateway_websocket_dropped", "poses not sent to WebSocket clients that fell behind"
        ).add_metric([], gateway.websocket_dropped)
        counter(
            "depthpose_gateway_cameras_forgotten",
            "camera states dropped (quiet, or too many cameras) without a live service",
        ).add_metric([], gateway.cameras_forgotten)
        yield from families.values()
