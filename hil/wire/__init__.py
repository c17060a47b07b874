"""The wire format of the harness: the DBC (`hil.dbc`), frame packing (`frames`, numba hot
path), DBC decoding for tools (`dbc`) and trace recording/reading (`trace`).

Sits below the nodes and the runner (hil/nodes) and above nothing: it imports neither
firmware nor plant. Import the submodules directly; this package imports nothing so that
`import hil.wire.frames` does not pay for cantools.
"""
