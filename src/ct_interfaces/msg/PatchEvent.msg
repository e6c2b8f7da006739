# When a patch that exists in only one of two neighbouring keyframes appears or vanishes
# (paper section III.C: it grows from a root-only source, or collapses into a root-only sink).

uint8 CREATE = 0
uint8 DELETE = 1

string label          # the patch's label
uint8 kind            # CREATE or DELETE
float64 time          # seconds from the start: CREATE, the patch starts to grow here;
                      #   DELETE, the patch has vanished by here
