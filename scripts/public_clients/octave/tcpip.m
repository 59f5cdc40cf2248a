% A MATLAB-style tcpip client object for GNU Octave, enough for the KST MATLAB client.
%
% The KST MATLAB toolbox talks to the robot through MATLAB's Instrument Control
% tcpip object: tcpip(host, port, 'NetworkRole', 'client'), the properties
% TransferDelay, Timeout and Status, and fopen, fprintf (command + LF), fgets
% (one line including its LF, or what arrived before the timeout) and fclose.
% Octave's instrument-control package has a tcp object without fgets, so this
% class provides those calls on top of its tcp, tcp_write and tcp_read
% functions. Put its folder on the path after 'pkg load instrument-control'.
%
% TransferDelay is accepted and ignored (the octave tcp socket keeps Nagle on);
% the KST clients are lock-step, so that only adds latency.

classdef tcpip < handle
  properties
    RemoteHost = '';
    RemotePort = 80;
    NetworkRole = 'client';
    Timeout = 10;
    TransferDelay = 'on';
    Status = 'closed';
  end

  properties (Access = private)
    socket = [];
  end

  methods
    function obj = tcpip (host, port, varargin)
      obj.RemoteHost = host;
      obj.RemotePort = port;
      for k = 1:2:numel (varargin)
        obj.(varargin{k}) = varargin{k + 1};
      end
    end

    function fopen (obj)
      obj.socket = tcp (obj.RemoteHost, obj.RemotePort);
      obj.Status = 'open';
    end

    function count = fprintf (obj, varargin)
      % fprintf (obj, cmd) sends cmd and LF; fprintf (obj, format, args...) formats first.
      if numel (varargin) == 1
        text = [varargin{1}, "\n"];
      else
        text = sprintf (varargin{1}, varargin{2:end});
      end
      count = tcp_write (obj.socket, uint8 (text));
    end

    function line = fgets (obj)
      % One line including its LF; after Timeout seconds, what has arrived (maybe '').
      line = '';
      deadline = time () + obj.Timeout;
      while true
        remaining_ms = round ((deadline - time ()) * 1000);
        if remaining_ms <= 0
          warning ('tcpip:fgets', 'tcpip: fgets timed out after %g s', obj.Timeout);
          return;
        end
        [data, count] = tcp_read (obj.socket, 1, remaining_ms);
        if count > 0
          line = [line, char(data)];
          if data(end) == 10
            return;
          end
        end
      end
    end

    function fclose (obj)
      if ! isempty (obj.socket)
        fclose (obj.socket);
        obj.socket = [];
      end
      obj.Status = 'closed';
    end
  end
end
