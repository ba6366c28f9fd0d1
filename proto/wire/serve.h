// What every process of the session shares for gRPC: starting a server on an address (port 0
// = picked by the OS) with the project's message limits and keepalive, channels with the same
// settings, and a clean stop on SIGINT/SIGTERM.
#pragma once

#include <grpcpp/grpcpp.h>

#include <atomic>
#include <chrono>
#include <thread>
#include <memory>
#include <string>
#include <vector>

#include "tp/core/status.h"

namespace tp::wire {

struct RunningServer {
  std::unique_ptr<grpc::Server> server;
  std::string address;  // host:port actually bound
};

Result<RunningServer> start_server(const std::string& address, const std::vector<grpc::Service*>& services);

// A channel with the message limits and keepalive pings (a dead peer is noticed in seconds).
std::shared_ptr<grpc::Channel> make_channel(const std::string& target);

// SIGINT and SIGTERM set a flag instead of killing the process.
void install_stop_signals();
bool stop_requested();
// Sleeps until a stop signal or until `limit` has passed (limit <= 0: no limit).
void wait_for_stop(std::chrono::milliseconds limit);

// Sets `stop` when a stop signal arrives, for loops that watch a flag; ends with its scope
// (after setting `stop`).
class StopOnSignal {
 public:
  explicit StopOnSignal(std::atomic<bool>& stop);
  ~StopOnSignal();

 private:
  std::atomic<bool>& stop_;
  std::thread thread_;
};

}  // namespace tp::wire
