"""The live browser app (``mwip app``; extra ``app``): push the robot, watch it recover.

The simulation runs on the server from the loop of :func:`mwip.simulate`, advanced in
windows of samples (:mod:`mwip.app.live`); each page owns its run (:mod:`mwip.app.session`),
streamed over a WebSocket (:mod:`mwip.app.server`) to a canvas page shipped in the
package; a run is kept as a scenario file, CSV, npz or GIF (:mod:`mwip.app.export`).
Starlette and uvicorn are imported only when the server starts (docs/app.md).
"""

from mwip.app.live import LiveRun
from mwip.app.session import Session

__all__ = ["LiveRun", "Session"]
