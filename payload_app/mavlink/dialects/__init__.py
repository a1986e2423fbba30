"""Private MAVLink dialects: each ``<name>.xml`` with the module mavgen made of it (``<name>.py``).

Regenerate a module after editing its XML: ``payload-app mavlink regen-dialect``.
"""
