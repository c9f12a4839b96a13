"""The web pilot console (pure): request checks (:mod:`.commands`), who may command (:mod:`.access`), the 3D
scene's data (:mod:`.scene`), the local web server (:mod:`.server`) and the page (``static/``).
:mod:`coman_valve_ros.nodes.console_node` connects them to the topics."""
