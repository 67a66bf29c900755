"""Everything that crosses the car-trainer link, one module per job; import from the module
that owns a name (this package re-exports nothing).

The original L2D code sent pickles over an unauthenticated public broker with QoS 0 (remote
code execution for anyone on the broker, silent losses; see L2D_FACTS.md, "Known
weaknesses"). Here nothing from the wire is ever unpickled (no ``pickle``, no ``torch.load``,
no ``numpy.load(allow_pickle=True)``), every message is versioned, size-limited and checked,
and a bad message raises :class:`~.framing.ProtocolError` with one short ``.reason`` and
changes nothing: no file left behind, no partial state.

- :mod:`.topics`: the MQTT topics per car and their wildcards, ``QOS``, car id checks,
  ``car_id_from_topic``.
- :mod:`.framing`: ``PROTOCOL_VERSION``, the binary frame (magic, header length, JSON header,
  payload), ``Limits``, ``ProtocolError``, strict JSON and the field checks all messages use.
- :mod:`.messages`: the JSON messages ``Ack`` and ``Status``.
- :mod:`.weights`: weights frames (safetensors payload; the spec is
  :mod:`donkey_l2d.tensor_spec`'s).
- :mod:`.episode_archive`: episode frames (a tub folder as a tar), ``DuplicateEpisode``, the
  crash-safe store on the trainer; the tub's manifest and catalogs are read by
  :mod:`donkey_l2d.tubs`.
"""
