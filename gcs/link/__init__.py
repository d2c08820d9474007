"""MAVLink link layer: byte transports (`transport`), pure encodings (`codec`) and the framed link (`mavlink_link`)."""
