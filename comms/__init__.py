"""comms: the messages agents and the world exchange, and the transports that move them.

The message schema (:mod:`comms.messages`), the signed wire format (:mod:`comms.codec`), the
link model of limited communication (:mod:`comms.links`), and the transports: in-memory
queues (:mod:`comms.memory`) and Eclipse Zenoh (:mod:`comms.zenoh_transport`). The only
package that imports zenoh and msgpack.
"""
