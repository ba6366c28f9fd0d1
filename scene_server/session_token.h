// Join tokens: the scene server gives each party a token derived from the session's join
// secret, so a site server (which joined with the same secret) can check a client's token
// without asking the scene server. A keyed 128-bit mix, not a cryptographic MAC: it keeps
// honest mistakes and stray clients out of a session, not an attacker who has the secret.
#pragma once

#include <cstdint>
#include <cstdio>
#include <string>

namespace tp {

inline std::string session_token(const std::string& secret, const std::string& session_id, const std::string& party_id) {
  uint64_t h[2] = {0x9e3779b97f4a7c15ull, 0xc2b2ae3d27d4eb4full};
  const std::string key = secret + '\x1f' + session_id + '\x1f' + party_id;
  for (int round = 0; round < 2; ++round)
    for (unsigned char c : key)
      for (uint64_t& v : h) {
        v ^= c + 0x100 * uint64_t(round);
        v *= 0x100000001b3ull;
        v ^= v >> 29;
      }
  char out[40];
  std::snprintf(out, sizeof out, "%016llx%016llx", (unsigned long long)h[0], (unsigned long long)h[1]);
  return out;
}

}  // namespace tp
