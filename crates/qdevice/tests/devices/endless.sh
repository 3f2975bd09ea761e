#!/bin/sh
# A device that answers the handshake with one line that never ends (17 MiB and more).
read -r line
head -c 20000000 /dev/zero | tr '\0' 'x'
