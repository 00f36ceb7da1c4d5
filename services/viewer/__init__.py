"""Live viewer service: one camera's tracks (and a decimated event preview) in a web page.

:mod:`~services.viewer.board` keeps the latest state (one row per live track, counters, recent
events) and renders it as one JSON frame; :mod:`~services.viewer.web` serves the static page
(``static/``: plain HTML/JS/CSS, no build step) and pushes frames to browsers with Server-Sent
Events at a bounded rate, latest frame only; :mod:`~services.viewer.service` wires zenoh
subscribers (ring channels, never back-pressuring the pipeline) to the board.
"""
