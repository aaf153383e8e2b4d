"""notify stage: alarm raises, clears and acknowledgements delivered to people (MQTT, webhooks).

The store queues every alarm transition in its ``outbox`` table in the alarm's own transaction
(:meth:`edgeagent.store.db.Store.raise_alarm` & co.); :class:`~edgeagent.notify.sender.OutboxSender`, a
thread of the daemon, drains it in order to each configured sink and moves that sink's cursor only once
the sink has acknowledged the event. Delivery is at least once: a sink may see an event twice (after a
timeout or a crash between the send and the cursor's commit), never miss one that the outbox still
holds; every event carries a stable ``id`` so that receivers can drop repeats.
"""

from edgeagent.notify.events import SEVERITY_RANK, event_payload, sink_name, topic_safe
from edgeagent.notify.sender import OutboxSender, make_sink
from edgeagent.notify.sinks import MqttSink, Sink, WebhookSink, signature

__all__ = [
    "OutboxSender",
    "Sink",
    "MqttSink",
    "WebhookSink",
    "make_sink",
    "event_payload",
    "sink_name",
    "topic_safe",
    "signature",
    "SEVERITY_RANK",
]
