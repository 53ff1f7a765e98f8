/*
 * ebike_abi.c - host builds only: the sizes of the kit's structs, so that a
 * binding (tests/firmware, firmware/ckit.py over ctypes) can check its
 * layouts against the compiler's before it passes a pointer.
 */
#include <stddef.h>

#include "../ebike_estimator.h"
#include "../ebike_link.h"
#include "../ebike_wire.h"

size_t ebike_abi_size(int what);

size_t ebike_abi_size(int what)
{
    switch (what) {
    case 0: return sizeof(ebike_real);
    case 1: return sizeof(ebike_config);
    case 2: return sizeof(ebike_sample);
    case 3: return sizeof(ebike_outputs);
    case 4: return sizeof(ebike_observer);
    case 5: return sizeof(ebike_link);
    case 6: return sizeof(ebike_hello_msg);
    case 7: return sizeof(ebike_sensor_msg);
    case 8: return sizeof(ebike_estimate_msg);
    case 9: return offsetof(ebike_observer, coef);
    case 10: return sizeof(ebike_mount);
    case 11: return sizeof(ebike_step_coef);
    default: return 0;
    }
}
