#include "tp/core/memory.h"

#if defined(__GLIBC__)
#include <malloc.h>
#endif

namespace tp {

void tune_allocator_for_frames() {
#if defined(__GLIBC__)
  // Serve blocks up to 256 MiB from the heap and keep up to 512 MiB of freed memory mapped.
  mallopt(M_MMAP_THRESHOLD, 256 << 20);
  mallopt(M_TRIM_THRESHOLD, 512 << 20);
#endif
}

}  // namespace tp
