#pragma once
// The hardware tests' fixture: Debian's rosmaster on a free port (one per test process,
// ROS_MASTER_URI set before the back-ends initialise ROS) and `mcscan serve sim-dvrk` as a child
// process (stdin: fault commands; stdout: its timestamped event lines). Real middleware, real TCP.
#include <arpa/inet.h>
#include <fcntl.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <poll.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "mcscan/live/hardware_backends.h"
#include "mcscan_test.h"

namespace mcscan::test {

inline int free_port() {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = 0;
  bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a);
  socklen_t len = sizeof a;
  getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len);
  close(fd);
  return ntohs(a.sin_port);
}

inline bool port_open(int port) {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = htons(static_cast<std::uint16_t>(port));
  const bool ok = connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0;
  close(fd);
  return ok;
}

/// A child process with its stdin and stdout piped; SIGINT then SIGKILL at destruction.
class Child {
 public:
  Child(const std::vector<std::string>& argv, const std::vector<std::string>& env = {}) {
    int in[2], out[2];
    if (pipe(in) != 0 || pipe(out) != 0) throw std::runtime_error("pipe");
    pid_ = fork();
    if (pid_ == 0) {
      dup2(in[0], 0);
      dup2(out[1], 1);
      close(in[1]);
      close(out[0]);
      for (const auto& e : env) putenv(const_cast<char*>(strdup(e.c_str())));
      std::vector<char*> a;
      for (const auto& s : argv) a.push_back(const_cast<char*>(s.c_str()));
      a.push_back(nullptr);
      execvp(a[0], a.data());
      _exit(127);
    }
    close(in[0]);
    close(out[1]);
    in_ = in[1];
    out_ = out[0];
  }
  ~Child() {
    stop(SIGINT, 5.0);
    close(in_);
    close(out_);
  }
  pid_t pid() const { return pid_; }
  void write_line(const std::string& s) {
    const std::string l = s + "\n";
    [[maybe_unused]] const ssize_t n = ::write(in_, l.data(), l.size());
  }
  /// The next stdout line containing `needle` within timeout_s (other lines are kept in log()).
  std::optional<std::string> wait_line(const std::string& needle, double timeout_s) {
    const auto until = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
    for (;;) {
      const auto nl = buf_.find('\n');
      if (nl != std::string::npos) {
        std::string line = buf_.substr(0, nl);
        buf_.erase(0, nl + 1);
        log_ += line + "\n";
        if (line.find(needle) != std::string::npos) return line;
        continue;
      }
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(until - std::chrono::steady_clock::now()).count();
      if (left <= 0) return std::nullopt;
      pollfd pf{out_, POLLIN, 0};
      if (poll(&pf, 1, static_cast<int>(left)) <= 0) continue;
      char b[4096];
      const ssize_t n = read(out_, b, sizeof b);
      if (n <= 0) return std::nullopt;
      buf_.append(b, static_cast<std::size_t>(n));
    }
  }
  const std::string& log() const { return log_; }
  /// False once the process has exited (its status then kept for wait/stop); drains its output.
  bool running() {
    if (pid_ <= 0) return false;
    (void)wait_line("\x01never\x01", 0.005);
    int st = 0;
    if (waitpid(pid_, &st, WNOHANG) != pid_) return true;
    pid_ = -1;
    status_ = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
    return false;
  }
  /// Waits up to timeout_s for the process to exit by itself (then SIGKILL), reading its output
  /// meanwhile (a full pipe would block it); the exit status, or -1.
  int wait(double timeout_s) {
    if (pid_ <= 0) return status_;
    const auto until = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
    int st = 0;
    while (waitpid(pid_, &st, WNOHANG) == 0) {
      if (std::chrono::steady_clock::now() > until) {
        kill(pid_, SIGKILL);
        waitpid(pid_, &st, 0);
        break;
      }
      (void)wait_line("\x01never\x01", 0.05);  // drains the pipe into the log
    }
    pid_ = -1;
    status_ = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
    return status_;
  }
  /// Sends `sig` and waits up to timeout_s (then SIGKILL); the exit status, or -1.
  int stop(int sig, double timeout_s) {
    if (pid_ <= 0) return status_;
    kill(pid_, sig);
    const auto until = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
    int st = 0;
    while (waitpid(pid_, &st, WNOHANG) == 0) {
      if (std::chrono::steady_clock::now() > until) {
        kill(pid_, SIGKILL);
        waitpid(pid_, &st, 0);
        break;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    pid_ = -1;
    status_ = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
    return status_;
  }

 private:
  pid_t pid_ = -1;
  int in_ = -1, out_ = -1, status_ = -1;
  std::string buf_, log_;
};

/// The UTC time at the start of a "sim-dvrk: <utc> <event>" line.
inline double event_time(const std::string& line) { return std::stod(line.substr(line.find(": ") + 2)); }

/// One rosmaster per test process (ROS is initialised once per process, on the first back-end).
inline bool start_master(std::string& why) {
  static int port = 0;
  static std::unique_ptr<Child> master;
  static TempDir home;
  if (port != 0) return true;
  if (std::system("command -v rosmaster >/dev/null 2>&1") != 0) {
    why = "rosmaster not installed (apt-get install python3-rosmaster)";
    return false;
  }
  port = free_port();
  const std::string uri = "http://127.0.0.1:" + std::to_string(port) + "/";
  setenv("ROS_MASTER_URI", uri.c_str(), 1);
  setenv("ROS_HOME", home.path().c_str(), 1);
  setenv("ROS_IP", "127.0.0.1", 1);
  master = std::make_unique<Child>(std::vector<std::string>{"rosmaster", "--core", "-p", std::to_string(port)});
  for (int i = 0; i < 100 && !port_open(port); ++i) std::this_thread::sleep_for(std::chrono::milliseconds(50));
  if (!port_open(port)) {
    why = "rosmaster did not open port " + std::to_string(port);
    return false;
  }
  return true;
}

/// `mcscan serve sim-dvrk` on the test's master and a free OpenIGTLink port.
class SimDvrk {
 public:
  explicit SimDvrk(std::vector<std::string> extra = {}) : igtl_port_(free_port()) {
    std::vector<std::string> argv{mcscan_bin(), "serve", "sim-dvrk", "--igtl-port", std::to_string(igtl_port_)};
    argv.insert(argv.end(), extra.begin(), extra.end());
    child_ = std::make_unique<Child>(argv);
    ready_ = child_->wait_line("ready", 60.0).has_value();
  }
  bool ready() const { return ready_; }
  int igtl_port() const { return igtl_port_; }
  Child& child() { return *child_; }

 private:
  int igtl_port_;
  std::unique_ptr<Child> child_;
  bool ready_ = false;
};

#define MCSCAN_REQUIRE_BACKEND(name)                                                              \
  if (!::mcscan::live::hardware_backend_built(name)) GTEST_SKIP() << "back-end '" << name << "' not built " \
                                                                  "(ROS 1 / OpenIGTLink not found at configure time)"
#define MCSCAN_REQUIRE_MASTER()                          \
  do {                                                   \
    std::string why_;                                    \
    if (!::mcscan::test::start_master(why_)) GTEST_SKIP() << why_; \
  } while (0)

}  // namespace mcscan::test
