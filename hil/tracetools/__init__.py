"""Trace tools (hil/tracetools): read, check, decode, plot, compare and play CAN traces.

A trace is every frame of a run (`hil run` writes trace.log and trace.blf) or of a real
drive (candump, a Vector logger, anything python-can reads: .log, .blf, .asc). These
modules sit above the wire format (hil/wire: frames, DBC, trace files) and below the
`hil trace` and `hil replay` commands:

- `load`:    `load_trace(path) -> Trace`, frames as numpy arrays, truncation found and
             reported by position instead of a traceback;
- `inspect`: `inspect_trace(trace) -> TraceInfo`: counts, ticks, duration, IDs, gaps,
             CRC errors, reordering, unknown IDs (`hil trace info`);
- `compare`: per-signal tolerances and the frame-by-frame comparison shared by
             `hil replay --check` and `hil trace diff`;
- `decode`, `plot`, `diff`: `hil trace decode|plot|diff`;
- `play`:    timed replay onto a live bus, like can-utils' canplayer (`hil replay --onto`).
"""
