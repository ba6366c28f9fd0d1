#include "wire/serve.h"

#include <atomic>
#include <csignal>
#include <thread>

#include "wire/capture_wire.h"

namespace tp::wire {

namespace {
std::atomic<bool> g_stop{false};
void on_signal(int) { g_stop = true; }
}  // namespace

// Both ends ping every 2 s and drop a peer silent for 3 s more: a crashed party leaves the
// roster within about 5 s.
constexpr int kKeepaliveMs = 2000, kKeepaliveTimeoutMs = 3000;

Result<RunningServer> start_server(const std::string& address, const std::vector<grpc::Service*>& services) {
  grpc::ServerBuilder b;
  int port = 0;
  b.AddListeningPort(address, grpc::InsecureServerCredentials(), &port);
  b.SetMaxReceiveMessageSize(kMaxMessageBytes);
  b.SetMaxSendMessageSize(kMaxMessageBytes);
  b.AddChannelArgument(GRPC_ARG_KEEPALIVE_TIME_MS, kKeepaliveMs);
  b.AddChannelArgument(GRPC_ARG_KEEPALIVE_TIMEOUT_MS, kKeepaliveTimeoutMs);
  b.AddChannelArgument(GRPC_ARG_KEEPALIVE_PERMIT_WITHOUT_CALLS, 1);
  b.AddChannelArgument(GRPC_ARG_HTTP2_MIN_RECV_PING_INTERVAL_WITHOUT_DATA_MS, 500);
  b.AddChannelArgument(GRPC_ARG_HTTP2_MAX_PING_STRIKES, 0);
  for (grpc::Service* s : services) b.RegisterService(s);
  RunningServer r;
  r.server = b.BuildAndStart();
  if (!r.server || port <= 0) return Status::error("cannot listen on " + address);
  const size_t colon = address.rfind(':');
  r.address = (colon == std::string::npos ? address : address.substr(0, colon)) + ":" + std::to_string(port);
  return r;
}

std::shared_ptr<grpc::Channel> make_channel(const std::string& target) {
  grpc::ChannelArguments args;
  args.SetMaxSendMessageSize(kMaxMessageBytes);
  args.SetMaxReceiveMessageSize(kMaxMessageBytes);
  args.SetInt(GRPC_ARG_KEEPALIVE_TIME_MS, kKeepaliveMs);
  args.SetInt(GRPC_ARG_KEEPALIVE_TIMEOUT_MS, kKeepaliveTimeoutMs);
  args.SetInt(GRPC_ARG_KEEPALIVE_PERMIT_WITHOUT_CALLS, 1);
  args.SetInt(GRPC_ARG_HTTP2_MAX_PINGS_WITHOUT_DATA, 0);
  return grpc::CreateCustomChannel(target, grpc::InsecureChannelCredentials(), args);
}

void install_stop_signals() {
  std::signal(SIGINT, on_signal);
  std::signal(SIGTERM, on_signal);
  std::signal(SIGPIPE, SIG_IGN);
}

bool stop_requested() { return g_stop.load(); }

void wait_for_stop(std::chrono::milliseconds limit) {
  const auto end = std::chrono::steady_clock::now() + limit;
  while (!g_stop.load()) {
    if (limit.count() > 0 && std::chrono::steady_clock::now() >= end) return;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
}

StopOnSignal::StopOnSignal(std::atomic<bool>& stop) : stop_(stop) {
  thread_ = std::thread([this] {
    while (!stop_) {
      if (g_stop.load()) stop_ = true;
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
  });
}

StopOnSignal::~StopOnSignal() {
  stop_ = true;
  thread_.join();
}

}  // namespace tp::wire
