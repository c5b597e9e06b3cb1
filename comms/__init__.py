"""comms: the messages agents and the world exchange, and the transports that move them.

The only package that will import zenoh and msgpack (the distributed runtime).
"""
