#!/usr/bin/env python3
"""ndicapi_client.py HOST PORT ROM SECONDS OUT.csv — NDI's own Combined API client
(ndicapi's ndiOpenNetwork, PyPI package 'ndicapi', module ndicapy) against a tracker
over TCP: INIT, a passive tool from a ROM file (PHRQ, ndiPVWRFromFile, PINIT, PENA),
the wired tools PHSR:02 lists (PINIT, PENA), TSTART, then BX:0801 about 120 times a
second for SECONDS, writing frame,handle,status,qw,qx,qy,qz,x,y,z,rms per handle per
reply. Used by tests/it_ndicapi_net.sh against polaris-sim --tcp. Exit 0, or 1 with the
failing command and ndicapi's error string."""
import sys
import time

import ndicapy as ndi


def command(dev, cmd):
    reply = ndi.ndiCommand(dev, cmd)
    err = ndi.ndiGetError(dev)
    if err != ndi.NDI_OKAY:
        sys.exit("ndicapi: %s: %s" % (cmd, ndi.ndiErrorString(err)))
    return reply


def main():
    host, port, rom, seconds, out = sys.argv[1], int(sys.argv[2]), sys.argv[3], float(sys.argv[4]), sys.argv[5]
    dev = ndi.ndiOpenNetwork(host, port)
    if not dev:
        sys.exit("ndicapi: ndiOpenNetwork(%s, %d) failed" % (host, port))
    command(dev, "INIT:")
    command(dev, "PHRQ:*********1****")
    passive = ndi.ndiGetPHRQHandle(dev)
    ndi.ndiPVWRFromFile(dev, passive, rom)
    if ndi.ndiGetError(dev) != ndi.NDI_OKAY:
        sys.exit("ndicapi: PVWR from %s: %s" % (rom, ndi.ndiErrorString(ndi.ndiGetError(dev))))
    command(dev, "PHSR:02")
    handles = [ndi.ndiGetPHSRHandle(dev, i) for i in range(ndi.ndiGetPHSRNumberOfHandles(dev))]
    for h in handles:
        command(dev, "PINIT:%02X" % h)
        command(dev, "PENA:%02XD" % h)
    command(dev, "TSTART:")
    n = 0
    with open(out, "w") as f:
        f.write("frame,handle,status,qw,qx,qy,qz,x,y,z,rms\n")
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            command(dev, "BX:0801")
            for h in handles:
                hb = bytes([h])
                frame = ndi.ndiGetBXFrame(dev, hb)
                tr = ndi.ndiGetBXTransform(dev, hb)
                if isinstance(tr, tuple):
                    f.write("%d,%d,valid,%s\n" % (frame, h, ",".join("%.9g" % v for v in tr)))
                else:
                    f.write("%d,%d,%s,,,,,,,,\n" % (frame, h, str(tr).lower()))
            n += 1
            time.sleep(1 / 120)
    command(dev, "TSTOP:")
    ndi.ndiCloseNetwork(dev)
    print("ndicapi: %d BX replies, handles %s (passive %d)" % (n, handles, passive))


if __name__ == "__main__":
    main()
