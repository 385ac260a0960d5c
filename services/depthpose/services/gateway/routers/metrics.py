"""``/api/v1/metrics`` (JSON) and ``/metrics`` (Prometheus text format 0.0.4), the same numbers."""

from __future__ import annotations

import math

from fastapi import APIRouter
from fastapi.responses import PlainTextResponse

from depthpose.messages import REASONS
from depthpose.services.gateway.deps import StateDep
from depthpose.services.gateway.schemas import Health, MetricsReport, Percentiles

router = APIRouter(tags=["metrics"])

PROMETHEUS_CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"
_QUANTILES = (("0.5", "p50"), ("0.95", "p95"), ("0.99", "p99"))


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
def get_prometheus(state: StateDep) -> PlainTextResponse:
    return PlainTextResponse(render_prometheus(state.metrics(), state.health()), media_type=PROMETHEUS_CONTENT_TYPE)


def _label_value(value: str) -> str:
    return value.replace("\\", "\\\\").replace("\n", "\\n").replace('"', '\\"')


def _number(value: float) -> str:
    if math.isnan(value):
        return "NaN"
    if math.isinf(value):
        return "+Inf" if value > 0 else "-Inf"
    return repr(float(value)) if not float(value).is_integer() else str(int(value))


class _Exposition:
    """Metric families in the text format: HELP and TYPE once, then the samples."""

    def __init__(self) -> None:
        self._families: dict[str, tuple[str, str, list[str]]] = {}

    def add(self, name: str, kind: str, help_text: str, value: float | None, /, **labels: str) -> None:
        if value is None:
            return
        family = self._families.setdefault(name, (kind, help_text, []))
        text = ",".join(f'{k}="{_label_value(v)}"' for k, v in labels.items())
        family[2].append(f"{name}{{{text}}} {_number(value)}" if text else f"{name} {_number(value)}")

    def quantiles(self, name: str, help_text: str, values: Percentiles | None, /, **labels: str) -> None:
        if values is None:
            return
        for quantile, field in _QUANTILES:
            self.add(name, "gauge", help_text, getattr(values, field), **labels, quantile=quantile)

    def text(self) -> str:
        lines: list[str] = []
        for name, (kind, help_text, samples) in self._families.items():
            lines += [f"# HELP {name} {help_text}", f"# TYPE {name} {kind}", *samples]
        return "\n".join(lines) + "\n"


def render_prometheus(report: MetricsReport, health: Health) -> str:
    """The Prometheus text exposition of a metrics report and the health."""
    out = _Exposition()
    out.add("depthpose_up", "gauge", "1 when /health is ok", 1.0 if health.status == "ok" else 0.0)
    out.add(
        "depthpose_zenoh_connected",
        "gauge",
        "1 when the gateway's zenoh session is connected",
        1.0 if health.zenoh == "connected" else 0.0,
    )
    for camera_health in health.cameras:
        out.add(
            "depthpose_camera_healthy",
            "gauge",
            "1 when every required service of the camera is live, none reports a problem (e.g. a stalled "
            "camera) and none is still starting",
            0.0 if camera_health.missing or camera_health.unhealthy or camera_health.starting else 1.0,
            camera=camera_health.camera,
        )
    for camera in report.cameras:
        c = camera.camera
        out.add("depthpose_poses_total", "counter", "poses the gateway received", camera.poses, camera=c)
        out.add("depthpose_pose_fps", "gauge", "poses per second over the last seconds", camera.pose_fps, camera=c)
        out.quantiles(
            "depthpose_pose_latency_ms", "capture-to-pose latency over the last poses, ms", camera.latency_ms, camera=c
        )
        for stage in camera.stages:
            labels = {"camera": c, "service": stage.service}
            out.add(
                "depthpose_service_instances",
                "gauge",
                "live instances of a service (liveliness)",
                stage.instances,
                **labels,
            )
            if stage.reporting:
                out.add(
                    "depthpose_stage_published_total", "counter", "messages a stage published", stage.frames, **labels
                )
                out.add(
                    "depthpose_stage_dropped_total",
                    "counter",
                    "input messages a stage dropped unprocessed",
                    stage.dropped,
                    **labels,
                )
                out.add(
                    "depthpose_stage_dropped_warmup_total",
                    "counter",
                    "input messages a stage dropped before its first output",
                    stage.dropped_warmup,
                    **labels,
                )
                for source, n in stage.received.items():
                    out.add(
                        "depthpose_stage_received_total",
                        "counter",
                        "messages a stage received, per input",
                        n,
                        **labels,
                        input=source,
                    )
                for reason in sorted({*REASONS, *stage.rejected_by_reason}):  # every reason, 0 too
                    n = stage.rejected_by_reason.get(reason, 0)
                    out.add(
                        "depthpose_stage_rejected_total",
                        "counter",
                        "input messages a stage rejected, per reason",
                        n,
                        **labels,
                        reason=reason,
                    )
            out.add("depthpose_stage_fps", "gauge", "messages a stage publishes per second", stage.fps, **labels)
            out.quantiles(
                "depthpose_stage_latency_ms",
                "processing time per frame over the last poses, ms",
                stage.latency_ms,
                **labels,
            )
    for kind, n in report.gateway.rejected.items():
        out.add("depthpose_gateway_rejected_total", "counter", "invalid messages the gateway ignored", n, kind=kind)
    out.add(
        "depthpose_gateway_websocket_clients", "gauge", "WebSocket clients connected", report.gateway.websocket_clients
    )
    out.add(
        "depthpose_gateway_websocket_dropped_total",
        "counter",
        "poses not sent to WebSocket clients that fell behind",
        report.gateway.websocket_dropped,
    )
    out.add(
        "depthpose_gateway_cameras_forgotten_total",
        "counter",
        "camera states dropped (quiet, or too many cameras) without a live service",
        report.gateway.cameras_forgotten,
    )
    return out.text()
