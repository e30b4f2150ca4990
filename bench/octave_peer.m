% Peer timings for bench/run.sh: Octave's control package on the same CSV.
%   octave-cli -q bench/octave_peer.m DATA.csv n4sid|arx OUT.txt
% Writes "read_s=.. estimate_s=.. eig=re,im;re,im;..." to OUT.txt. The time
% is measured inside Octave (start-up not included): the CSV read (dlmread)
% and the estimation, n4sid of order 6 with s = 20 block rows, or arx with
% na = nb = 20. Only u and y are used: these estimators do not take r.
pkg load control
args = argv ();
file = args{1}; tool = args{2}; out = args{3};
t0 = tic;
M = dlmread (file, ",", 1, 0);
read_s = toc (t0);
dt = M(2,1) - M(1,1);
u = M(:, 4:5); y = M(:, 6:7);
clear M;
t1 = tic;
dat = iddata (y, u, dt);
switch tool
  case "n4sid"
    sys = n4sid (dat, 6, "s", 20);
  case "arx"
    sys = arx (dat, "na", 20, "nb", 20);
  otherwise
    error ("unknown tool %s", tool);
end
estimate_s = toc (t1);
if (isa (sys, "ss"))
  p = eig (sys.a);
else
  p = pole (sys);
end
f = fopen (out, "w");
fprintf (f, "read_s=%.4f estimate_s=%.4f eig=", read_s, estimate_s);
for i = 1:numel (p)
  if (i > 1) fprintf (f, ";"); end
  fprintf (f, "%.12g,%.12g", real (p(i)), imag (p(i)));
end
fprintf (f, "\n");
fclose (f);
