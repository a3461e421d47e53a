"""The live side (ControlDesk-style): decimated signals, scope captures, online parameters.

Nothing here runs in the loop process except :mod:`hilrt.rt.live.loopside` (the
loop's end of the command mailbox: an O(1), array-allocation-free poll between
ticks). The Foxglove WebSocket server (:mod:`hilrt.rt.live.server`) runs in a
non-real-time process fed from the tick ring. See docs/live-view.md.
"""
