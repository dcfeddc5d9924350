#include "igtl_wire.h"

#include <arpa/inet.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstring>

namespace mcscan::live::igtl_wire {

int connect_to(const std::string& host, int port, std::string& why) {
  addrinfo hints{};
  hints.ai_family = AF_UNSPEC;
  hints.ai_socktype = SOCK_STREAM;
  addrinfo* res = nullptr;
  const int rc = getaddrinfo(host.c_str(), std::to_string(port).c_str(), &hints, &res);
  if (rc != 0) {
    why = std::string("cannot resolve '") + host + "': " + gai_strerror(rc);
    return -1;
  }
  int fd = -1;
  for (addrinfo* a = res; a; a = a->ai_next) {
    fd = socket(a->ai_family, a->ai_socktype, a->ai_protocol);
    if (fd < 0) continue;
    if (connect(fd, a->ai_addr, a->ai_addrlen) == 0) break;
    why = std::strerror(errno);
    close(fd);
    fd = -1;
  }
  freeaddrinfo(res);
  if (fd >= 0) {
    const int one = 1;
    setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
  }
  return fd;
}

int listen_on(int port, std::string& why) {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  if (fd < 0) {
    why = std::strerror(errno);
    return -1;
  }
  const int one = 1;
  setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_ANY);
  a.sin_port = htons(static_cast<std::uint16_t>(port));
  if (bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0 || listen(fd, 4) != 0) {
    why = std::strerror(errno);
    close(fd);
    return -1;
  }
  return fd;
}

int read_exact(int fd, void* data, std::size_t n, double timeout_s) {
  auto* p = static_cast<char*>(data);
  const auto until = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
  while (n > 0) {
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(until - std::chrono::steady_clock::now()).count();
    if (left <= 0) return -1;
    pollfd pf{fd, POLLIN, 0};
    const int r = poll(&pf, 1, static_cast<int>(left));
    if (r == 0) return -1;
    if (r < 0) {
      if (errno == EINTR) continue;
      return -2;
    }
    const ssize_t got = recv(fd, p, n, 0);
    if (got == 0) return 0;
    if (got < 0) {
      if (errno == EINTR || errno == EAGAIN) continue;
      return errno == ECONNRESET ? 0 : -2;
    }
    p += got;
    n -= static_cast<std::size_t>(got);
  }
  return 1;
}

bool write_all(int fd, const void* data, std::size_t n) {
  const auto* p = static_cast<const char*>(data);
  while (n > 0) {
    const ssize_t w = send(fd, p, n, MSG_NOSIGNAL);
    if (w < 0) {
      if (errno == EINTR) continue;
      return false;
    }
    p += w;
    n -= static_cast<std::size_t>(w);
  }
  return true;
}

igtl::ImageMessage::Pointer pack_image(const cv::Mat& grey, const std::string& device, double timestamp_s,
                                       double sx, double sy) {
  CV_Assert(grey.type() == CV_8UC1);
  auto msg = igtl::ImageMessage::New();
  msg->SetDimensions(grey.cols, grey.rows, 1);
  msg->SetSpacing(static_cast<float>(sx), static_cast<float>(sy), 1.0f);
  msg->SetScalarTypeToUint8();
  msg->SetNumComponents(1);
  msg->SetDeviceName(device.c_str());
  auto ts = igtl::TimeStamp::New();
  ts->SetTime(timestamp_s);
  msg->SetTimeStamp(ts);
  msg->AllocateScalars();
  auto* dst = static_cast<std::uint8_t*>(msg->GetScalarPointer());
  for (int r = 0; r < grey.rows; ++r) std::memcpy(dst + static_cast<std::size_t>(r) * grey.cols, grey.ptr(r), grey.cols);
  igtl::Matrix4x4 m;
  igtl::IdentityMatrix(m);
  msg->SetMatrix(m);
  msg->Pack();
  return msg;
}

}  // namespace mcscan::live::igtl_wire
