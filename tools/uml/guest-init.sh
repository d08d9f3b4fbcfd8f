#!/bin/sh
# PID 1 of the UML guest (see uml.py): hand over to the Python init with the host's interpreter.
# CANRIG_UML_PYTHON, CANRIG_UML_INIT and CANRIG_UML_SPEC come from the kernel command line.
if [ -z "$CANRIG_UML_PYTHON" ] || [ -z "$CANRIG_UML_INIT" ]; then
    echo "canrig-uml: guest-init.sh: CANRIG_UML_PYTHON/CANRIG_UML_INIT not set on the boot line" >/dev/console
    echo o >/proc/sysrq-trigger 2>/dev/null
    exec sleep 1000000
fi
exec "$CANRIG_UML_PYTHON" -I -S "$CANRIG_UML_INIT"
