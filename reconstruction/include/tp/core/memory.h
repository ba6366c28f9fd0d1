// Process-wide allocator settings for the real-time loops: per-frame buffers of a few hundred
// kilobytes to megabytes would otherwise be mapped and unmapped by glibc on every frame (its
// mmap threshold), each costing page faults on first touch. Call once at the start of main.
#pragma once

namespace tp {

void tune_allocator_for_frames();

}  // namespace tp
