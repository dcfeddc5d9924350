#pragma once
// OpenIGTLink on plain POSIX sockets: the library packs and unpacks messages, the sockets are ours
// (poll with timeouts, a closed connection told apart from a silent one).
#include <igtlImageMessage.h>
#include <igtlMessageHeader.h>

#include <opencv2/core.hpp>
#include <string>

namespace mcscan::live::igtl_wire {

/// Connects to host:port; returns the socket or -1 (errno text in `why`).
int connect_to(const std::string& host, int port, std::string& why);
/// Listens on port (all interfaces, SO_REUSEADDR); returns the socket or -1.
int listen_on(int port, std::string& why);
/// Reads exactly n bytes within timeout_s: 1 done, 0 peer closed, -1 timeout, -2 error.
int read_exact(int fd, void* data, std::size_t n, double timeout_s);
/// Writes all of data (MSG_NOSIGNAL); false when the peer went away.
bool write_all(int fd, const void* data, std::size_t n);

struct ImageFrame {
  std::string device;
  double timestamp_s = 0;  // the message's timestamp (UTC seconds)
  cv::Mat image;           // CV_8UC1
};

/// Packs an 8-bit grey image as an IMAGE message (PlusServer style: device name, timestamp,
/// spacing in mm, identity orientation).
igtl::ImageMessage::Pointer pack_image(const cv::Mat& grey, const std::string& device, double timestamp_s,
                                       double spacing_x_mm, double spacing_y_mm);

}  // namespace mcscan::live::igtl_wire
